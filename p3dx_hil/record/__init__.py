"""The run folder, written as the run goes so that a crash loses nothing up to the crash.

    runs/<YYYYmmdd-HHMMSS>/
      config.yaml    the effective config, written first
      ticks.csv      one row per tick, flushed every tick (true pose columns: NaN without a simulator)
      events.log     one timestamped line per event (connect, fault, stop), flushed every line
      run.mcap       Foxglove-viewable poses, true poses, telemetry, formation and events, flushed every tick
      summary.json   statistics, replaced atomically every `summary_every` ticks and at the end
      <robot>.wire.jsonl  the raw bytes of each captured link (`drivers.capture`), flushed every chunk

Modules: `folder` (making the folder; `RunRecorder`, the run loop's listener that writes it), `ticks`
(ticks.csv's writer and its reader, for `plot` and `replay`), `mcap_log` (run.mcap, written and read),
`stats` (summary.json's statistics). This one is the folder's file names only: cheap to import.
"""

TICKS_CSV, EVENTS_LOG, RUN_MCAP, SUMMARY_JSON, CONFIG_YAML = (
    "ticks.csv", "events.log", "run.mcap", "summary.json", "config.yaml",
)
