"""The environment's ways out that its owner does not call: a Ctrl-C in the step's own work after the tick, and an
env left unclosed at the interpreter's exit. The robots stop either way and the episode's record says why."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest
from test_env import assert_every_robot_stopped

pytest.importorskip("pettingzoo")

from p3dx_hil.learning.env import FormationEnv


def test_a_ctrl_c_while_the_step_computes_its_rewards_stops_the_robots_at_once(tmp_path, monkeypatch):
    env = FormationEnv(steps=50, run_dir=tmp_path)
    env.reset(seed=0)
    env.step(dict.fromkeys(env.agents, (0.2, 0.0)))

    def interrupted(*args):
        raise KeyboardInterrupt

    monkeypatch.setattr(env, "_stage_costs", interrupted)  # after the tick's command went out
    with pytest.raises(KeyboardInterrupt):
        env.step(dict.fromkeys(env.agents, (0.2, 0.0)))
    assert env.experiment is None and env.result is not None  # the episode closed on the way out, not at close()
    assert_every_robot_stopped(env)
    summary = json.loads((tmp_path / "episode-0001" / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == "interrupted (Ctrl-C)"
    env.close()


def test_an_env_left_unclosed_at_exit_stops_its_robots_and_says_so_without_a_traceback(tmp_path):
    script = tmp_path / "owner.py"
    out = tmp_path / "env"
    script.write_text(textwrap.dedent(f"""
        from p3dx_hil.learning.env import FormationEnv

        env = FormationEnv(steps=50, run_dir={str(out)!r})
        env.reset(seed=0)
        for _ in range(5):
            env.step({{a: (0.2, 0.0) for a in env.agents}})
        # no env.close(): the interpreter's exit closes it
    """))
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr
    summary = json.loads((out / "episode-0001" / "summary.json").read_text())
    assert summary["finished"] and summary["steps_done"] == 5  # the five ticks acted on
    assert summary["stop_reason"] == "closed at exit (the env was never closed)"
