"""The results page: the paper's claims checked on hand-built numbers, and the page written from an eval folder."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from selfsup_motion_ros.commands.results import VARIANTS, claims, write_page

REPO = Path(__file__).resolve().parents[1]


def _metrics(static: float, slow: float, fast: float) -> dict[str, float]:
    out = {"frames": 7.0}
    for group, value in (("static", static), ("slow", slow), ("fast", fast)):
        for h in ("0.5", "1.0"):
            out[f"{group}/mean_{h}s"] = value
            out[f"{group}/median_{h}s"] = value / 2
    return out


def _table(**rows: tuple[float, float, float]) -> dict[str, dict[str, float]]:
    return {name.replace("_", "+"): _metrics(*values) for name, values in rows.items()}


def test_claims_that_hold():
    lines = claims(_table(zero=(0.0, 2.0, 10.0), plain=(0.5, 1.5, 6.0), mc=(0.1, 1.2, 5.0),
                          mc_pr=(0.05, 1.0, 4.0), supervised=(0.02, 0.5, 2.5)))
    assert len(lines) == 4 and all(line.startswith("- holds") for line in lines), lines
    assert "static 0.050 vs 0.500" in lines[0]


def test_claims_that_fail_say_so_with_the_numbers():
    metrics = _table(zero=(0.0, 2.0, 10.0), plain=(0.5, 1.5, 6.0), mc=(0.3, 1.2, 5.0), mc_pr=(0.05, 2.5, 7.0),
                     supervised=(0.02, 0.5, 2.5))
    metrics["mc+pr-l1"] = _metrics(0.01, 1.9, 10.0)
    lines = claims(metrics)
    assert len(lines) == 5

    def line(claim: str) -> str:
        return next(x for x in lines if x.split(": ", 1)[1].startswith(claim))

    assert line("the full method beats plain Chamfer").startswith("- does NOT hold")
    assert line("the mask cuts static error by at least half").startswith("- does NOT hold")  # 0.3 > 0.25
    assert "7.000 vs 2 x 2.500" in line("the full method's fast-group mean error is at most 2x")
    zero_line = line("everything learned beats zero flow")
    assert zero_line.startswith("- does NOT hold") and "mc+pr-l1" in zero_line and "mc+pr," in zero_line
    # the paper's form 0.05 / 2.5 / 7.0 against the code's 0.01 / 1.9 / 10.0: better in one group of three
    assert line("the paper's symmetric squared Chamfer").startswith("- does NOT hold")
    assert "static 0.050 vs 0.010, slow 2.500 vs 1.900, fast 7.000 vs 10.000" in line("the paper's symmetric")


def test_page_has_both_tables_the_budget_and_pictures(tmp_path):
    variants = ["zero", "mc+pr", "supervised"]
    eval_dir = tmp_path / "out" / "eval"
    eval_dir.mkdir(parents=True)
    metrics = {"zero": _metrics(0.0, 2.0, 10.0), "mc+pr": _metrics(0.05, 1.0, 4.0),
               "supervised": _metrics(0.02, 0.5, 2.5)}
    (eval_dir / "metrics.json").write_text(json.dumps(metrics))
    (eval_dir / "error_by_speed.png").write_bytes(b"\x89PNG fake")
    run = tmp_path / "out" / "runs" / "mc+pr"
    run.mkdir(parents=True)
    (run / "timing.json").write_text(json.dumps({"steps": 297, "seconds": 216.4}))
    page = tmp_path / "docs" / "results.md"
    args = argparse.Namespace(config=str(REPO / "config" / "results_cpu.yaml"), train=["bags/train-1"],
                              heldout=["bags/heldout-101"], out=str(tmp_path / "out"), page=str(page))
    write_page(page, eval_dir=eval_dir, variants=variants, args=args)
    text = page.read_text()
    assert text.count("| method |") == 2  # 1.0 s and 0.5 s tables
    for name in variants:
        assert f"| {name}: {VARIANTS[name][0]} |" in text
    assert "Grid 128 x 128 cells of 0.5 m" in text and "7 sweeps of heldout-101" in text
    assert "| mc+pr | 0 | 216 |" in text and "| zero | 0 | not recorded |" in text
    assert (page.with_suffix("") / "error_by_speed.png").read_bytes() == b"\x89PNG fake"
    assert "![error_by_speed.png](results/error_by_speed.png)" in text
