"""Issue 12 through ``tools.pair``: the signed link (§1 interop), the degraded link (§4) and the soak (§6).

Real processes on ephemeral loopback ports, each short enough for ``make test``: the full-size
figures are ``python -m tools.degraded`` and ``python -m tools.soak --duration 3600``
(docs/reliability.md).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from companion.mavlink import framer
from tools import degraded, soak
from tools.pair import PairConfig, PairConfigError, read_pair, run_pair, summarize, write_pair_report

pytestmark = [pytest.mark.slow, pytest.mark.integration]

PASSPHRASE = "issue twelve interop passphrase"
#: MAVLink 2's incompat flag of a signed packet (header byte 2)
IFLAG_SIGNED = 0x01
INCOMPAT_FLAGS_OFFSET = 2


def _key_file(tmp_path: Path) -> Path:
    key = tmp_path / "signing.key"
    key.write_text(PASSPHRASE + "\n")
    return key


def test_signed_pair_flies_the_paper_demo(tmp_path: Path) -> None:
    """§1 interop: the companion with a key talks to a signed SITL through the fatal-fault demo."""
    key = _key_file(tmp_path)
    # ×5: at ×20 a loaded machine's wall-clock lag of the companion is 20× as much sim time, and
    # the fatal climb-and-hold is marginal enough for that to decide a crash (docs/reliability.md)
    run = run_pair(PairConfig("rectangle_fatal", tmp_path / "run", speedup=5.0, duration_s=175.0,
                              signing_key=key))
    report = write_pair_report(run)
    assert run.ok, run.error
    s = summarize(read_pair(tmp_path / "run"), run.scenario_path)
    assert s.severity and s.severity[-1].value == "PARKING"
    p = s.parking
    assert p is not None and p.touchdown is not None and 0.0 < p.touchdown.speed_m_s <= 0.6
    assert s.armed_at_end is False and not s.crashed
    # Both directions signed: every packet in the companion's tlog (what it received and sent).
    buf = (tmp_path / "run" / "companion.tlog").read_bytes()
    flags = [buf[r.packet.start + INCOMPAT_FLAGS_OFFSET] for r in framer.iter_tlog(buf, 0)
             if buf[r.packet.start] == framer.STX_V2]
    assert len(flags) > 1000 and all(f & IFLAG_SIGNED for f in flags)
    # The key is never written out.
    for path in (tmp_path / "run").iterdir():
        if path.suffix in (".json", ".jsonl", ".log", ".md", ".csv"):
            assert PASSPHRASE not in path.read_text(errors="replace"), path
    assert "signed" in report.read_text()


def test_missing_key_file_is_refused_naming_it(tmp_path: Path) -> None:
    with pytest.raises(PairConfigError, match="no_such.key"):
        run_pair(PairConfig("scenario1_f1", tmp_path, duration_s=5.0, signing_key=tmp_path / "no_such.key"))


def test_chaos_proxy_impairs_both_ways_and_reports(tmp_path: Path) -> None:
    spec = "loss=0.1,delay=20ms,jitter=50ms,dup=0.02,outage=10s+3s,seed=1"
    run = run_pair(PairConfig("scenario1_f1", tmp_path, speedup=20.0, duration_s=20.0, chaos=spec))
    report = write_pair_report(run)
    assert run.ok, run.error
    stats = json.loads((tmp_path / "pair.json").read_text())["chaos_stats"]
    fw, rv = stats["forward"], stats["reverse"]
    assert fw["received"] > 1000 and rv["received"] > 0
    # about 10 % lost, a 3 s outage out of 20 s dropped, duplicates and reordering from the jitter
    assert 0.05 < fw["dropped_loss"] / fw["received"] < 0.15
    assert 0.08 < fw["dropped_outage"] / fw["received"] < 0.25
    assert fw["duplicated"] > 0 and fw["reordered"] > 0
    assert "tools.chaos" in report.read_text()


def test_bad_chaos_spec_is_refused(tmp_path: Path) -> None:
    with pytest.raises(PairConfigError, match="delay=20"):
        run_pair(PairConfig("scenario1_f1", tmp_path, duration_s=5.0, chaos="delay=20"))


def test_degraded_scenario1_estimate_within_twice_the_clean_link(tmp_path: Path) -> None:
    fig = degraded.run_figures(tmp_path, ("scenario1",), degraded.DEFAULT_SPEC, degraded.DEFAULT_OUTAGE_S,
                               speedup=20.0, free_flights=0, free_duration_s=1.0)
    assert fig.rows and fig.all_hold, fig.table()


def test_degraded_fault_free_noisy_flight_raises_nothing(tmp_path: Path) -> None:
    fig = degraded.run_figures(tmp_path, ("free",), degraded.DEFAULT_SPEC, degraded.DEFAULT_OUTAGE_S,
                               speedup=20.0, free_flights=1, free_duration_s=120.0)
    assert fig.rows and fig.all_hold, fig.table()


#: companion events that are decisions about a fault (docs/companion.md, events schema)
DECISION_EVENTS = frozenset({"detection", "isolation", "severity", "strategy", "parking", "action", "resume"})


def _decision_events(path: Path) -> list[dict[str, object]]:
    return [e for e in map(json.loads, path.read_text().splitlines()) if e.get("type") in DECISION_EVENTS]


def test_short_soak_is_clean_and_repeatable(tmp_path: Path) -> None:
    # RSS growth is not judged here: 40 s of sim time is mostly the processes' start-up.
    soak.main(["--duration", "40", "--out", str(tmp_path), "--json", str(tmp_path / "soak.json")])
    doc = json.loads((tmp_path / "soak.json").read_text())
    runs = doc["runs"]
    assert len(runs) == 2
    for r in runs:
        assert r["samples"] == r["expected_samples"]
        assert sum(n for k, n in r["dropped"].items() if k not in soak.NOT_A_DROP) == 0
    # The SITL's flight is deterministic, the pair is not: when the companion's first sample and
    # its commands' ACKs fall (sim time) depends on the wall clock, so the two runs' traces and
    # ACK events may differ (tools/soak.py says so). What must repeat are the decisions: in a
    # fault-free soak, none in either run.
    decisions = [_decision_events(tmp_path / name / "events.jsonl") for name in ("run1", "run2")]
    assert decisions == [[], []], decisions
