"""The run folder, written as the run goes so that a crash loses nothing up to the crash.

    runs/<YYYYmmdd-HHMMSS>/
      config.yaml    the effective config, written first
      ticks.csv      one row per tick, flushed every tick (true pose columns: NaN without a simulator)
      events.log     one timestamped line per event (connect, fault, stop), flushed every line
      run.mcap       Foxglove-viewable poses, true poses, telemetry, formation and events, flushed every tick
      summary.json   statistics, replaced atomically every `summary_every` ticks and at the end
      <robot>.wire.jsonl  the raw bytes of each captured link (`drivers.capture`), flushed every chunk
      formation.png  the figure (`p3dx_hil.output.plots`), drawn at the end unless --no-plot

Modules: `folder` (making the folder; `RunRecorder`, the run loop's listener that writes it), `ticks`
(ticks.csv's writer and its reader, for `plot` and `replay`), `mcap_log` (run.mcap, written and read),
`stats` (summary.json's statistics), `appendfile` (a file written in whole flushes, cut back to the last whole one
when a write fails). This one holds the folder's file names and `cause`: cheap to import.
"""

from __future__ import annotations

import errno
from pathlib import Path

TICKS_CSV, EVENTS_LOG, RUN_MCAP, SUMMARY_JSON, CONFIG_YAML, FIGURE_PNG = (
    "ticks.csv", "events.log", "run.mcap", "summary.json", "config.yaml", "formation.png",
)


def cause(exc: OSError, path: Path) -> str:
    """Why `path` cannot be written, in a few words."""
    if exc.errno == errno.EEXIST:  # mkdir(exist_ok=True) raises it only for a non-folder
        return "names a file, not a folder"
    if exc.errno == errno.ENOTDIR:
        file = next((p for p in reversed(path.parents) if p.exists() and not p.is_dir()), None)
        return f"{file} is a file, not a folder" if file else "a part of it is not a folder"
    words = {errno.ENOSPC: "disk full", errno.EDQUOT: "disk quota exceeded", errno.EFBIG: "file too large"}
    return words.get(exc.errno or 0) or (exc.strerror or str(exc)).lower()
