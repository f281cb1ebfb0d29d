"""The link-state words and the one-second rate meter (drivers.health)."""

from __future__ import annotations

import csv
import io
import json

import pytest

from drivers.health import LinkState, RateMeter


def test_link_state_is_the_plain_word_everywhere_it_is_written() -> None:
    assert [s.value for s in LinkState] == ["connecting", "ok", "stale", "reconnecting", "fault", "closed"]
    out = io.StringIO()
    csv.writer(out).writerow([LinkState.STALE])
    assert out.getvalue().strip() == "stale" and f"{LinkState.OK}" == str(LinkState.OK) == "ok"
    assert json.dumps({"link": LinkState.FAULT}) == '{"link": "fault"}'
    assert LinkState("reconnecting") is LinkState.RECONNECTING and LinkState.CLOSED == "closed"


def test_rate_meter_counts_intervals_over_the_last_window() -> None:
    meter = RateMeter(1.0)
    assert meter.rate == 0.0 and meter.last is None
    for i in range(25):
        meter.add(i * 0.1)
    assert meter.rate == pytest.approx(10.0) and meter.last == pytest.approx(2.4)


def test_rate_meter_min_span_keeps_a_burst_from_reading_as_a_rate() -> None:
    burst = RateMeter(1.0, min_span=0.5)
    burst.add(0.0)
    burst.add(0.001)
    assert burst.rate == pytest.approx(2.0)
