"""The AR.Drone CONFIG handshake (issue 15) against a drone that acknowledges as protocols.md A.2 says: bit 6 set
on a CONFIG, cleared by AT*CTRL=..,5,0 (node-ar-drone's test-UdpControl.js: the CTRL after the ACK, the next
CONFIG only once the ACK has been reset, a 500 ms ACK timeout)."""

import pytest

from drivers.ardrone.at import AtEncoder, AtError, SequenceGate, parse_datagram
from drivers.ardrone.handshake import ConfigHandshake
from drivers.ardrone.navdata import State


class AckingDrone:
    """The drone's side of the handshake: runs commands through its sequence gate, keeps the ACK bit."""

    def __init__(self, acks: bool = True, ack: bool = False):
        self.acks, self.ack = acks, ack
        self.gate = SequenceGate()
        self.config: dict[str, str] = {}

    def receive(self, commands: list[str]) -> None:
        parsed, problems = parse_datagram("".join(commands).encode())
        assert not problems
        for c in parsed:
            if not self.gate.accept(c):
                continue
            if c.name == "CONFIG" and self.acks:
                self.config[c.args[0]] = c.args[1]
                self.ack = True
            elif c.name == "CTRL" and c.args == (5, 0):
                self.ack = False

    @property
    def state(self) -> State:
        return State.NAVDATA_DEMO | (State.COMMAND_ACK if self.ack else State(0))


def run(handshake: ConfigHandshake, drone: AckingDrone, seconds: float, dt: float = 0.01) -> list[tuple[float, str]]:
    sent, t = [], 0.0
    while t < seconds:
        commands = handshake.poll(t, drone.state)
        sent += [(round(t, 3), c) for c in commands]
        drone.receive(commands)
        t += dt
    return sent


def test_configs_go_one_at_a_time_each_acknowledged_and_cleared():
    handshake = ConfigHandshake(AtEncoder())
    handshake.put("general:navdata_demo", True)
    handshake.put("control:euler_angle_max", 0.2094)
    drone = AckingDrone()
    sent = run(handshake, drone, 0.5)
    assert [c for _, c in sent] == ['AT*CONFIG=1,"general:navdata_demo","TRUE"\r', "AT*CTRL=2,5,0\r",
                                    'AT*CONFIG=3,"control:euler_angle_max","0.209400"\r', "AT*CTRL=4,5,0\r"]
    assert drone.config == {"general:navdata_demo": "TRUE", "control:euler_angle_max": "0.209400"}
    assert handshake.idle and all(r.ok for r in handshake.results) and len(handshake.results) == 2


def test_an_unacknowledged_config_is_retried_then_fails_naming_its_key():
    handshake = ConfigHandshake(AtEncoder(), attempts=3)
    handshake.put("control:altitude_max", 3000)
    handshake.put("general:navdata_demo", True)
    drone = AckingDrone(acks=False)
    sent = run(handshake, drone, 1.7)
    times = [t for t, c in sent if "altitude_max" in c]
    assert len(times) == 3 and times[1] - times[0] == pytest.approx(0.51, abs=0.011)   # every 0.5 s (+ a poll)
    failed = handshake.results[0]
    assert not failed.ok and failed.key == "control:altitude_max" and "3 tries" in failed.reason
    assert any("navdata_demo" in c for _, c in sent)   # the queue goes on with the next key


def test_a_stale_ack_is_cleared_before_the_config_is_sent():
    handshake = ConfigHandshake(AtEncoder())
    handshake.put("general:navdata_demo", True)
    drone = AckingDrone(ack=True)                      # left set by an earlier session
    sent = [c for _, c in run(handshake, drone, 0.3)]
    assert sent[0] == "AT*CTRL=1,5,0\r" and sent[1].startswith("AT*CONFIG=2,")
    assert handshake.results[0].ok


def test_a_bad_key_or_value_is_refused_when_queued():
    handshake = ConfigHandshake(AtEncoder())
    with pytest.raises(AtError, match="section:name"):
        handshake.put("navdata_demo", True)
    with pytest.raises(AtError, match="no quotes"):
        handshake.put("control:flight_anim", '8,"2000')
    assert handshake.idle and handshake.poll(0.0, State(0)) == []
