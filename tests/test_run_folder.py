"""A run folder that cannot be made, or a disk that fills mid-run: one line, the robots stopped, the records
readable up to the fault. The full disk is a budget of bytes under the recorder's writes (always), and a
small tmpfs in a private mount namespace (where one can be mounted)."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from drivers.clock import SimClock
from drivers.health import LinkState
from p3dx_hil.cli import main
from p3dx_hil.compose import runner
from p3dx_hil.config.run import default_config
from p3dx_hil.record import appendfile
from p3dx_hil.record.folder import RecordFault
from p3dx_hil.record.mcap_log import iter_mcap_messages
from p3dx_hil.record.ticks import read_ticks

ROOT = Path(__file__).resolve().parents[1]
DISK_FULL = re.compile(r"^p3dx-hil run: error: run folder (.+): disk full after step (\d+); robots stopped$")


@pytest.fixture
def connects(monkeypatch) -> list[str]:
    """The robots connected, in order (to see a refusal come before any)."""
    seen: list[str] = []
    real = runner.connect_robots

    def recording(config, *args, **kwargs):
        seen.extend(r.name for r in config.robots)
        return real(config, *args, **kwargs)

    monkeypatch.setattr(runner, "connect_robots", recording)
    return seen


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_an_out_naming_a_file_is_one_line_before_any_robot(tmp_path, capsys, connects):
    file = tmp_path / "notes.txt"
    file.write_text("mine\n")
    assert main(["run", "--fast", "--steps", "5", "--no-plot", "--out", str(file)]) == 2
    assert one_line(capsys.readouterr().err) == f"p3dx-hil run: error: run folder {file}: names a file, not a folder"
    assert connects == [] and file.read_text() == "mine\n"


def test_an_out_below_a_file_names_the_file(tmp_path, capsys, connects):
    file = tmp_path / "a"
    file.write_text("")
    out = file / "b" / "run"
    assert main(["run", "--fast", "--steps", "5", "--no-plot", "--out", str(out)]) == 2
    assert one_line(capsys.readouterr().err) == f"p3dx-hil run: error: run folder {out}: {file} is a file, not a folder"
    assert connects == []


def test_a_record_out_dir_naming_a_file_names_the_key(tmp_path, capsys, connects):
    file = tmp_path / "runs"
    file.write_text("")
    data = yaml.safe_load((ROOT / "p3dx_hil" / "configs" / "two_robot_embedded.yaml").read_text())
    data["record"] = {**data.get("record", {}), "out_dir": str(file)}
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump(data))
    assert main(["run", str(config), "--fast", "--steps", "5", "--no-plot"]) == 2
    line = one_line(capsys.readouterr().err)
    assert line == f"p3dx-hil run: error: {config}: record.out_dir {file}: names a file, not a folder"
    assert connects == []


class Disk:
    """A disk of `free` bytes under the recorder's writes: a write takes what fits, then ENOSPC."""

    def __init__(self, free: int) -> None:
        self.free, self._pwrite = free, os.pwrite

    def pwrite(self, fd: int, data: bytes, offset: int) -> int:
        if self.free <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        taken = self._pwrite(fd, data[: self.free], offset)
        self.free -= taken
        return taken


def test_a_disk_full_mid_run_stops_the_robots_and_leaves_every_file_readable(tmp_path, monkeypatch):
    monkeypatch.setattr(appendfile.os, "pwrite", Disk(60_000).pwrite)
    started: list[runner.Experiment] = []
    out = tmp_path / "run"
    with pytest.raises(RecordFault) as fault:
        runner.run_experiment(default_config(), clock=SimClock(), run_dir=out, on_start=started.append)
    match = re.fullmatch(rf"run folder {re.escape(str(out))}: disk full after step (\d+)", str(fault.value))
    assert match, str(fault.value)
    step = int(match[1])
    assert 10 < step < 500
    experiment = started[0]
    assert experiment.supervisor.halted and all(d.health.state == LinkState.CLOSED for d in experiment.supervisor.robots)
    rows = read_ticks(out / "ticks.csv", warn=pytest.fail)  # whole rows only: no cut last line
    assert rows["step"][-1] >= step and (out / "ticks.csv").read_bytes().endswith(b"\r\n")
    last_formation = [m for topic, _, m in iter_mcap_messages(out / "run.mcap") if topic == "/formation"][-1]
    assert last_formation["step"] >= step
    with open(out / "run.mcap", "rb") as f:  # nothing after the last whole record but the end of the file
        with pytest.raises(EndOfFile):
            for _ in StreamReader(f).records:
                pass
    summary = json.loads((out / "summary.json").read_text())  # (not on the budget: written whole)
    assert summary["stop_reason"] == str(fault.value) and summary["steps_done"] in (step, step + 1)


def test_the_summary_says_why_and_run_mcap_is_finished_where_the_disk_allows(tmp_path, monkeypatch):
    disk = Disk(60_000)
    monkeypatch.setattr(appendfile.os, "pwrite", disk.pwrite)
    out = tmp_path / "run"

    def room_again(experiment: runner.Experiment) -> None:  # the disk fills, then a file elsewhere is deleted
        real = experiment.recorder.record

        def record(tick):
            try:
                real(tick)
            finally:
                if experiment.recorder.fault:
                    disk.free = 10**9

        monkeypatch.setattr(experiment.recorder, "record", record)

    with pytest.raises(RecordFault) as fault:
        runner.run_experiment(default_config(), clock=SimClock(), run_dir=out, on_start=room_again)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] and summary["stop_reason"] == str(fault.value)
    with open(out / "run.mcap", "rb") as f:  # the indexed reader opens it: summary and footer written
        summary_section = make_reader(f).get_summary()
        assert summary_section is not None and summary_section.statistics is not None
    assert "stop     run folder" in (out / "events.log").read_text()


def mount_tmpfs(tmp_path: Path, script: str, size: str = "160k", options: str = "") -> subprocess.CompletedProcess[str]:
    """Run `script` (sh) with a tmpfs of `size` on $MNT, in a private mount namespace; skip where none can be made."""
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("no unshare to mount a private tmpfs")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    mount = f"mount -t tmpfs -o size={size}{options} tmpfs {mnt}"
    probe = subprocess.run([unshare, "--user", "--map-root-user", "--mount", "sh", "-c", mount],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {probe.stderr.strip()}")
    env = {**os.environ, "MNT": str(mnt), "PY": sys.executable, "OUT": str(tmp_path / "copy")}
    return subprocess.run([unshare, "--user", "--map-root-user", "--mount", "sh", "-c", f"{mount} && {script}"],
                          capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)


def test_a_real_full_disk_mid_run_is_one_line_exit_1(tmp_path):
    done = mount_tmpfs(tmp_path, '$PY -m p3dx_hil.cli run --fast --no-plot --out $MNT/run; echo "rc=$?"; cp -r $MNT/run $OUT')
    rc = re.search(r"rc=(\d+)", done.stdout)
    assert rc and rc[1] == "1", done.stdout + done.stderr
    match = DISK_FULL.match(one_line(done.stderr))
    assert match, done.stderr
    step = int(match[2])
    copy = tmp_path / "copy"
    assert read_ticks(copy / "ticks.csv", warn=pytest.fail)["step"][-1] >= step
    assert max(m["step"] for topic, _, m in iter_mcap_messages(copy / "run.mcap") if topic == "/formation") >= step


@pytest.mark.parametrize("options,prefill,cause", [(",ro", False, "read-only file system"), ("", True, "disk full")],
                         ids=["read-only", "full"])
def test_a_run_folder_on_a_read_only_or_full_disk_is_one_line_exit_2(tmp_path, options, prefill, cause):
    fill = "(cat /dev/zero > $MNT/fill 2>/dev/null; true) && " if prefill else ""
    done = mount_tmpfs(tmp_path, f'{fill}$PY -m p3dx_hil.cli run --fast --no-plot --out $MNT/run; echo "rc=$?"',
                       options=options)
    assert "rc=2" in done.stdout, done.stdout + done.stderr
    assert one_line(done.stderr) == f"p3dx-hil run: error: run folder {tmp_path / 'mnt' / 'run'}: {cause}"


def test_replay_of_a_capture_cut_mid_line_replays_its_whole_lines_with_a_note(tmp_path, capsys):
    lines = (ROOT / "tests" / "data" / "amrisim" / "step_profile.wire.jsonl").read_text().splitlines()
    whole, cut = tmp_path / "whole.wire.jsonl", tmp_path / "cut.wire.jsonl"
    whole.write_text("\n".join(lines[:-1]) + "\n")
    cut.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:20])  # what a full disk leaves
    assert main(["replay", str(whole), "--quiet"]) == 0
    expected = capsys.readouterr().out.replace(str(whole), str(cut))
    assert main(["replay", str(cut), "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert out == expected and "500 SIPs" not in out  # the same replay as the whole lines alone
    assert err == f"p3dx-hil replay: {cut}:{len(lines)}: skipped, cut short (no line end; the capture stopped mid-write)\n"


def test_summary_gives_every_pairs_separation_error_as_ticks_csv_shows_it(tmp_path):
    # four robots: the worst pair is not the only one to judge a formation by (issue 27, item 4)
    import csv
    import itertools
    import math

    from p3dx_hil.cli import main
    from p3dx_hil.config.run import load_run_config

    path = ROOT / "configs" / "run" / "four_robot_sim.yaml"
    out = tmp_path / "run"
    assert main(["run", str(path), "--fast", "--steps", "80", "--out", str(out), "--no-plot"]) == 0
    offsets = {r.name: r.offset for r in load_run_config(path).robots}
    rows = list(csv.DictReader((out / "ticks.csv").open()))
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["separation_error_by_pair"]) == 6
    for a, b in itertools.combinations(sorted(offsets), 2):
        wanted = math.dist(offsets[a], offsets[b])
        for prefix, key in (("", "separation_error_by_pair"), ("true_", "true_separation_error_by_pair")):
            errors = [abs(math.hypot(float(r[f"{a}.{prefix}x"]) - float(r[f"{b}.{prefix}x"]),
                                     float(r[f"{a}.{prefix}y"]) - float(r[f"{b}.{prefix}y"])) - wanted) for r in rows]
            stats = summary[key][f"{a}-{b}"]["all"]
            assert stats["ticks"] == len(rows) and math.isclose(stats["max_m"], max(errors), rel_tol=1e-9)
