"""Layout of the EKF state vector (world NED, SI units).

x = [north_m, east_m, down_m, v_north_m_s, v_east_m_s, v_down_m_s, roll_rad, pitch_rad, yaw_rad,
     wind_north_m_s, wind_east_m_s]

The wind is the horizontal velocity of the air over the ground (the direction it blows to, as the SITL's
truth.csv gives it): the friction of the point-mass model acts on the air-relative velocity v - w.
"""

N, E, D, VN, VE, VD, ROLL, PITCH, YAW, WN, WE = range(11)
DIM = 11
