"""Layout of the EKF state vector (world NED, SI units).

x = [north_m, east_m, down_m, v_north_m_s, v_east_m_s, v_down_m_s, roll_rad, pitch_rad, yaw_rad]
"""

N, E, D, VN, VE, VD, ROLL, PITCH, YAW = range(9)
DIM = 9
