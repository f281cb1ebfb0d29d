"""One agent per robot: the message codec, the in-process bus, and agents driving embedded robots over
real TCP in real time: the formation closes, and any agent's stop, silence or other policy stops them all;
last, two `p3dx-hil agent` processes talking over Zenoh on 127.0.0.1."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from drivers.clock import WallClock
from drivers.sip import Command
from helpers import free_port
from mock_robot.faults import Faults
from p3dx_hil.agents.protocol import Part
from p3dx_hil.agents.transport import AgentMessage, InProcessBus, TransportError
from p3dx_hil.compose.runner import build_controller, run_experiment
from p3dx_hil.config.run import AgentsConfig, default_config, load_run_config
from p3dx_hil.core.stops import Stop, StopKind, kind_of, lost_of
from p3dx_hil.core.supervisor import Check, Supervisor

ROOT = Path(__file__).resolve().parents[1]
STATE = (1.0, 2.0, 0.5, 0.1, 0.0)


def test_messages_round_trip_and_bad_ones_are_one_line_errors():
    message = AgentMessage("r0", 7, 0.7, STATE, (0.1, 0.0), (0.1, 0.2, 0.0, 0.0), (0.01, 0.0), "k", True, None)
    assert AgentMessage.decode(message.encode()) == message
    truthful = AgentMessage("r0", 7, 0.7, STATE, truth=(1.01, 2.0, 0.5))  # a simulator's robot
    assert AgentMessage.decode(truthful.encode()) == truthful
    lost = AgentMessage("r1", 8, 0.8, STATE, stop=Stop("stale link on r5: its agent is gone", StopKind.STALE_LINK,
                                                        ["r5"], lost=["r5"]))
    said = AgentMessage.decode(lost.encode())
    assert said == lost and lost_of(said.stop) == ("r5",)  # a stop says the agents it lost: every learner drops the episode
    newer = json.loads(message.encode()) | {"battery": 12.1}  # a newer agent's extra field is ignored
    assert AgentMessage.decode(json.dumps(newer).encode()) == message
    for data, what in ((b"\xff", "not JSON"), (b'{"robot": "r0"}', "needs at least"),
                       (b'{"robot": "r0", "seq": 1, "t": 0, "state": [1, 2]}', "expected 5 numbers"),
                       (b'{"robot": "r0", "seq": 1, "t": 0, "state": [1, 2, 3, 4, NaN]}', "non-finite"),
                       (b'{"robot": "r0", "seq": 1, "t": 0, "state": [1, 2, 3, 4, 5], "stop": "x", "lost": "r5"}',
                        "robot names")):
        with pytest.raises(TransportError) as caught:
            AgentMessage.decode(data)
        assert what in str(caught.value) and "\n" not in str(caught.value)


def test_a_stop_message_carries_its_kind_and_the_team_s_kinds_pass_on_to_the_other_agents():
    """The words are for people; the kind tells another agent how to end its episode: the team's kinds (the
    safety distance, the environment's bounds) as the same kind, any other (or an older agent's, which says no
    kind) as "agent stopped", a stop for good."""
    near = Stop("r0 and r1 0.9 m apart closing at 0.2 m/s: would come closer", StopKind.SAFETY_DISTANCE, ["r0", "r1"])
    said = AgentMessage.decode(AgentMessage("r1", 9, 0.9, STATE, stop=near).encode()).stop
    assert said == near and kind_of(said) is StopKind.SAFETY_DISTANCE
    older = json.loads(AgentMessage("r1", 9, 0.9, STATE, stop=near).encode())
    del older["stop_kind"]
    plain = AgentMessage.decode(json.dumps(older).encode()).stop
    newer = AgentMessage.decode(json.dumps(older | {"stop_kind": "meteor"}).encode()).stop
    supervisor = Supervisor([], safety_distance=0.6)
    for stop, kind in ((said, StopKind.SAFETY_DISTANCE), (plain, StopKind.PEER_STOPPED), (newer, StopKind.PEER_STOPPED),
                       (Stop("stale link on r1", StopKind.STALE_LINK), StopKind.PEER_STOPPED),
                       (Stop("r1 left the arena", StopKind.ARENA), StopKind.ARENA)):
        ours = supervisor.check([Check("r1", 5.0, 0.0, False, None, stopped=stop), Check("r0", 0.0, 0.0, False, None)],
                                [0.0, 0.0], [0.0, 0.0])
        assert kind_of(ours) is kind and ours == f"r1's agent stopped: {stop}", (stop, ours)


def test_the_bus_delivers_the_latest_message_to_the_others_only():
    bus = InProcessBus(WallClock())
    a, b = bus.transport(["r0"]), bus.transport(["r1"])
    a.publish(AgentMessage("r0", 2, 0.2, STATE))
    a.publish(AgentMessage("r0", 1, 0.1, STATE))  # late: dropped, the newer state stands
    assert a.latest() == {} and b.latest()["r0"].message.seq == 2 and b.latest()["r0"].count == 1
    b._inbox.deliver_bytes(b"garbage")
    assert b._inbox.bad_messages == 1 and set(b.latest()) == {"r0"}


def agent_config(tmp_path: Path, steps: int = 40):
    config = default_config(None)
    return replace(config, steps=steps, source=str(tmp_path / "agents.yaml"),
                   agents=AgentsConfig(peer_timeout=0.5, start_timeout=10.0))


def run_agents(tmp_path, config, faults=None, controllers=None, transports=None):
    """Each robot's agent in its own thread over one in-process bus, on the wall clock."""
    bus = InProcessBus(WallClock())
    results, fleets, errors = {}, {}, []

    def agent(name: str) -> None:
        try:
            peers = (transports or {}).get(name) or bus.transport([name])
            results[name], fleets[name] = run_experiment(
                config, clock=WallClock(), run_dir=tmp_path / name, part=Part.agent(name, peers),
                faults=faults, controller=(controllers or {}).get(name))
        except BaseException as exc:  # reported by the test
            errors.append(exc)

    threads = [threading.Thread(target=agent, args=(r.name,)) for r in config.robots]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors
    return results, fleets, bus


def test_two_agents_close_the_formation_and_each_records_the_whole_team(tmp_path):
    config = agent_config(tmp_path, steps=40)
    results, fleets, _ = run_agents(tmp_path, config)
    for name in ("r0", "r1"):  # the first agent through the schedule ends the run for both: one may be a tick short
        assert results[name].completed and results[name].steps >= 39, results[name].stop_reason
        assert fleets[name].robots.keys() == {name}  # each agent started and drove its own robot only
    assert max(results[name].steps for name in results) == 40
    ticks = {name: (tmp_path / name / "ticks.csv").read_text().splitlines() for name in ("r0", "r1")}
    header = ticks["r0"][0].split(",")
    rows = {name: [dict(zip(header, line.split(","), strict=True)) for line in ticks[name][1:]] for name in ticks}
    first, last = rows["r1"][0], rows["r1"][-1]
    assert float(last["separation_error"]) < 0.5 * float(first["separation_error"])  # the spacing closes
    # what r0's agent heard of r1 is what r1's agent measured: the agents' ticks are not aligned, so
    # the two may be up to two ticks apart, at most 0.4 m/s * 0.2 s; a stale or wrong copy is metres off
    for heard, own in zip(rows["r0"][1:], rows["r1"][1:], strict=False):
        assert abs(float(heard["r1.x"]) - float(own["r1.x"])) < 0.08
        assert abs(float(heard["r1.y"]) - float(own["r1.y"])) < 0.08
        # the peer's truth travels too; a true pose is as of its robot's last SIP, up to one more cycle old
        assert abs(float(heard["r1.true_x"]) - float(own["r1.true_x"])) < 0.4 * 0.3
    # every agent knows every robot's truth (its own simulator's, the others' messages): the true error
    assert all(results[name].summary["true_separation_error"]["all"]["ticks"] >= 38 for name in results)


def test_one_agents_fault_stops_every_robot_within_a_cycle_or_two(tmp_path):
    config = agent_config(tmp_path, steps=60)
    faults = {"r0": Faults(disconnect_at=2.5)}  # r0's link dies for good
    results, fleets, _ = run_agents(tmp_path, config, faults=faults)
    assert results["r0"].stop_reason.startswith("link fault on r0")
    assert results["r1"].stop_reason.startswith("r0's agent stopped: link fault on r0")
    assert results["r1"].halted_at - results["r0"].halted_at < 0.25
    firmware = fleets["r1"].robots["r1"].firmware
    last = [c.command for _, c in firmware.commands()][-4:]
    assert last == [Command.VEL, Command.RVEL, Command.ENABLE, Command.CLOSE]


class Relay:
    """A transport passing everything to `inner`; the faulty ones below change what `publish` does."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def publish(self, message):
        self.inner.publish(message)

    def latest(self):
        return self.inner.latest()

    def close(self):
        self.inner.close()


class Muted(Relay):
    """A transport that goes silent after `after` s, like an agent whose laptop froze."""

    def __init__(self, inner, after: float) -> None:
        super().__init__(inner)
        self.until = time.monotonic() + after

    def publish(self, message):
        if time.monotonic() < self.until:
            self.inner.publish(message)


def test_a_silent_agent_stops_the_others_after_the_peer_timeout_and_they_stop_it(tmp_path):
    config = agent_config(tmp_path, steps=80)
    bus = InProcessBus(WallClock())
    muted = Muted(bus.transport(["r0"]), after=3.0)
    results, _, _ = run_agents(tmp_path, config, transports={"r0": muted, "r1": bus.transport(["r1"])})
    assert results["r1"].stop_reason == "stale link on r0: no message from its agent in 0.5 s"
    assert results["r0"].stop_reason.startswith("r1's agent stopped: stale link on r0")  # it still hears r1


class Vanishing(Relay):
    """A transport whose agent is killed after `after` s: it closes without a stop, as a killed process's does."""

    def __init__(self, inner, after: float) -> None:
        super().__init__(inner)
        self.until, self.closed_at = time.monotonic() + after, None

    def publish(self, message):
        if self.closed_at is None and time.monotonic() >= self.until:
            self.closed_at = time.monotonic()
            self.inner.close()
        self.inner.publish(message)  # a closed transport sends nothing


def test_an_agent_gone_without_a_stop_stops_the_others_at_once_not_after_the_peer_timeout(tmp_path):
    config = agent_config(tmp_path, steps=80)
    bus = InProcessBus(WallClock())
    gone = Vanishing(bus.transport(["r0"]), after=3.0)
    results, _, _ = run_agents(tmp_path, config, transports={"r0": gone, "r1": bus.transport(["r1"])})
    assert results["r1"].stop_reason == "stale link on r0: its agent is gone (its transport closed without a stop)"
    assert results["r1"].halted_at - gone.closed_at < 0.25  # within a tick or two, not the 0.5 s of silence


def test_agents_with_different_policies_refuse_to_move(tmp_path):
    from controllers.deployment import FormationController, Policy

    config = agent_config(tmp_path, steps=40)
    own, _ = build_controller(config)
    other = FormationController(own.formation, own.reference, Policy(1.0, 1.5), lookahead=own.lookahead, dt=own.dt)
    results, fleets, _ = run_agents(tmp_path, config, controllers={"r1": other})
    for name in ("r0", "r1"):
        assert results[name].steps == 1 and "runs another policy" in results[name].stop_reason
        assert not [c for _, c in fleets[name].robots[name].firmware.commands(Command.VEL) if c.int_arg()]



def test_two_agent_processes_over_zenoh(tmp_path):
    pytest.importorskip("zenoh")
    data = yaml.safe_load((ROOT / "configs" / "run" / "two_robot_agents.yaml").read_text())
    data["agents"]["endpoints"] = {name: f"tcp/127.0.0.1:{free_port()}" for name in ("r0", "r1")}
    data["agents"]["key_prefix"] = f"p3dx/test{free_port()}"  # no crosstalk with any other run
    path = tmp_path / "agents.yaml"
    path.write_text(yaml.safe_dump(data))
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "p3dx_hil.cli", "agent", str(path), "--robot", name, "--steps", "30",
             "--out", str(tmp_path / name), "--no-plot"],
            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name in ("r0", "r1")
    }
    outputs = {name: proc.communicate(timeout=90) for name, proc in procs.items()}
    for name, proc in procs.items():
        assert proc.returncode == 0, outputs[name]
        summary = json.loads((tmp_path / name / "summary.json").read_text())
        assert summary["stop_reason"] == "completed" and summary["steps_done"] == 30
        assert set(summary["links"]) == {"r0", "r1"}  # the whole team, the peer through its messages
        peer = summary["links"]["r1" if name == "r0" else "r0"]
        assert 8.0 < peer["mean_sip_rate_hz"] < 12.0 and peer["sips_received"] >= 30  # its messages, 10 Hz
    assert load_run_config(path, ["two_robot_1m"]).agents.endpoints == tuple(data["agents"]["endpoints"].items())


@pytest.mark.parametrize(
    "change, robot, expected",
    [
        (lambda a: a["endpoints"].pop("r1"), "r0", "agents.endpoints.r1: found 'nothing (key missing)'"),
        (lambda a: a["endpoints"].update(r1="http://10.0.0.2"), "r0", "allowed a Zenoh endpoint like tcp/"),
        (lambda a: a["endpoints"].update(r9="tcp/10.0.0.9:7447"), "r0", "agents.endpoints.r9: found"),
        (lambda a: a.update(peer_timeout=0), "r0", "agents.peer_timeout: found 0"),
        (lambda a: a.update(key_prefix="p3dx/*"), "r0", "agents.key_prefix: found 'p3dx/*'"),
        (lambda a: None, "r7", "no robot named 'r7'"),
    ],
    ids=["missing-endpoint", "bad-endpoint", "unknown-robot-endpoint", "zero-timeout", "wildcard-key", "unknown-robot"],
)
def test_bad_agent_configs_are_one_line_exit_2(tmp_path, capsys, change, robot, expected):
    from p3dx_hil.cli import main

    data = yaml.safe_load((ROOT / "configs" / "run" / "two_robot_agents.yaml").read_text())
    change(data["agents"])
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    assert main(["agent", str(path), "--robot", robot, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err and str(path) in err
    assert not (tmp_path / "run").exists()


def test_an_endpoint_already_taken_is_one_line_exit_2(tmp_path, capsys):
    pytest.importorskip("zenoh")
    from p3dx_hil.cli import main

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        data = yaml.safe_load((ROOT / "configs" / "run" / "two_robot_agents.yaml").read_text())
        data["agents"]["endpoints"]["r0"] = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        path = tmp_path / "taken.yaml"
        path.write_text(yaml.safe_dump(data))
        assert main(["agent", str(path), "--robot", "r0", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot open a Zenoh session listening on" in err


def test_ctrl_c_on_one_agent_stops_the_other_at_once(tmp_path):
    config = agent_config(tmp_path, steps=100)
    bus = InProcessBus(WallClock())

    class Interrupting(Relay):
        """r0's transport; at its 20th tick the operator presses Ctrl-C in r0's agent."""

        def publish(self, message):
            self.inner.publish(message)
            if message.seq == 20 and not message.stop:
                raise KeyboardInterrupt

    results, errors = {}, []

    def agent(name, peers):
        try:
            results[name], _ = run_experiment(config, clock=WallClock(), run_dir=tmp_path / name,
                                              part=Part.agent(name, peers))
        except KeyboardInterrupt:
            results[name] = "interrupted"
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=agent, args=("r0", Interrupting(bus.transport(["r0"])))),
               threading.Thread(target=agent, args=("r1", bus.transport(["r1"])))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors and results["r0"] == "interrupted"
    assert results["r1"].stop_reason == "r0's agent stopped: interrupted (Ctrl-C)"
    r0_summary = json.loads((tmp_path / "r0" / "summary.json").read_text())
    assert r0_summary["stop_reason"] == "interrupted (Ctrl-C)"
    assert results["r1"].steps <= 22  # stopped within a tick or two of r0's last


def test_an_agent_checks_only_its_own_robots_port(tmp_path):
    from drivers.errors import LinkError
    from p3dx_hil.compose.runner import preflight

    config = agent_config(tmp_path)
    other = replace(config.robots[1], port="/dev/serial/by-id/on-the-other-laptop")
    config = replace(config, robots=(config.robots[0], other))
    preflight(config, only=["r0"])  # r1's adapter is plugged into another laptop
    with pytest.raises(LinkError, match=r"robots\[1\].port: no such port /dev/serial/by-id/on-the-other-laptop"):
        preflight(config, only=["r1"])
