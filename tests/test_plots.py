"""The Fig. 3-like figure of a run folder, and one-line refusals of a bad ticks.csv."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from test_recording import record_run

from drivers.errors import InputError
from p3dx_hil import cli
from p3dx_hil.output.plots import FIGURE_PNG, plot_run, read_ticks
from p3dx_hil.record import TICKS_CSV


@pytest.fixture(autouse=True)
def plot_only_cli(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real dispatcher with only `plot` in it (other subcommands are not this test's business)."""
    monkeypatch.setattr(cli, "COMMANDS", {"plot": cli.COMMANDS["plot"]})


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("run")
    record_run(path, steps=500)
    return path


def test_plot_run_writes_the_figure(run_dir: Path) -> None:
    out = plot_run(run_dir)
    assert out == run_dir / FIGURE_PNG
    assert out.stat().st_size > 20_000
    assert png_size(out) == (1500, 840)


def test_cli_plot_with_out(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fig3.png"
    assert cli.main(["plot", str(run_dir), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    assert png_size(out) == (1500, 840)


def test_read_ticks_gives_the_columns(run_dir: Path) -> None:
    trace = read_ticks(run_dir / TICKS_CSV)
    assert trace.robots == ("r0", "r1") and len(trace["t"]) == 500
    assert trace.robot("r1", "y")[0] == pytest.approx(-1.02)
    assert trace.phases[0] == "straight" and trace.phases[-1] == "circle"
    assert trace.stop_reason == "steps done"


def write_bad_csv(run_dir: Path, tmp_path: Path, row: int, column: str, value: str) -> Path:
    lines = (run_dir / TICKS_CSV).read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[row].split(",")
    cells[header.index(column)] = value
    lines[row] = ",".join(cells)
    (tmp_path / TICKS_CSV).write_text("\n".join(lines) + "\n")
    return tmp_path / TICKS_CSV


def test_a_bad_number_names_file_row_and_column(run_dir: Path, tmp_path: Path) -> None:
    path = write_bad_csv(run_dir, tmp_path, 7, "r1.x", "abc")
    with pytest.raises(InputError) as caught:
        plot_run(tmp_path)
    assert str(caught.value) == f"{path}: row 7 (line 8), column 'r1.x': found 'abc', expected a number"


def test_a_short_row_is_refused(run_dir: Path, tmp_path: Path) -> None:
    lines = (run_dir / TICKS_CSV).read_text().splitlines()
    (tmp_path / TICKS_CSV).write_text("\n".join([*lines[:3], lines[3][:20]]) + "\n")
    with pytest.raises(InputError) as caught:
        plot_run(tmp_path)
    fields = lines[0].count(",") + 1
    assert str(caught.value) == f"{tmp_path / TICKS_CSV}: row 3 (line 4): found 3 fields, expected {fields} like the header"


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty file, expected a header row"),
        ("step,t\n1,0.1\n", "header: missing column 'ref_x'"),
        ("step,t,ref_x,ref_y,min_separation,separation_error,phase\n", "header: missing column '<robot>.x'"),
    ],
)
def test_malformed_files(tmp_path: Path, content: str, message: str) -> None:
    (tmp_path / TICKS_CSV).write_text(content)
    with pytest.raises(InputError) as caught:
        plot_run(tmp_path)
    assert str(caught.value) == f"{tmp_path / TICKS_CSV}: {message}"


def test_header_only_and_missing_file(run_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / TICKS_CSV).write_text((run_dir / TICKS_CSV).read_text().splitlines()[0] + "\n")
    with pytest.raises(InputError, match="no tick rows after the header"):
        plot_run(tmp_path)
    assert cli.main(["plot", str(tmp_path / "nowhere")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"p3dx-hil plot: error: {tmp_path / 'nowhere' / TICKS_CSV}: no such file (a run folder holds ticks.csv)"
    )


@pytest.mark.parametrize("content, message", [
    (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\xff\xfe",
     "byte offset 0: found b'\\x89', expected UTF-8 text (is this a ticks.csv?)"),
    (b"x" * 200_000 + b"\n", "line 1: field larger than field limit (131072) (is this a ticks.csv?)"),
])
def test_a_binary_ticks_csv_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes,
                                        message: str) -> None:
    (tmp_path / TICKS_CSV).write_bytes(content)
    assert cli.main(["plot", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"p3dx-hil plot: error: {tmp_path / TICKS_CSV}: {message}\n"


def test_a_cut_last_row_is_skipped_and_the_rest_drawn(run_dir: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    text = (run_dir / TICKS_CSV).read_text()
    lines = text.splitlines()
    (tmp_path / TICKS_CSV).write_text("\n".join(lines[:40]) + "\n" + lines[40][:25])  # killed mid-write
    assert cli.main(["plot", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert out.strip() == str(tmp_path / FIGURE_PNG) and png_size(tmp_path / FIGURE_PNG) == (1500, 840)
    assert err == (f"p3dx-hil plot: {tmp_path / TICKS_CSV}: line 41: skipped, cut short "
                   "(no line end; the run stopped mid-write)\n")
    assert len(read_ticks(tmp_path / TICKS_CSV)["t"]) == 39


def test_a_ticks_csv_cut_inside_its_header_is_one_line(run_dir: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / TICKS_CSV).write_text((run_dir / TICKS_CSV).read_text()[:30])  # the disk filled at the header
    assert cli.main(["plot", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"p3dx-hil plot: error: {tmp_path / TICKS_CSV}: line 1: the header is cut "
                                       "short (no line end; the run stopped mid-write)\n")


def test_a_figure_that_cannot_be_written_is_one_line(run_dir: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "file" / "formation.png"
    (tmp_path / "file").write_text("")  # a file where the folder should be
    assert cli.main(["plot", str(run_dir), "--out", str(out)]) == 2
    assert capsys.readouterr().err == (f"p3dx-hil plot: error: {out}: figure not written: {tmp_path / 'file'} "
                                       "is a file, not a folder\n")
