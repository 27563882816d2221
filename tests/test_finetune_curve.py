"""benchmarks/finetune_curve.py end to end on tiny frames: LabelMe polygons that rasterise to
the exact labels, the rows it writes, and a re-run that skips or resumes them."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks import finetune_curve as fc  # noqa: E402

TINY = ROOT / "training" / "configs" / "tiny.yaml"


def test_polygons_rebuild_nested_holes_exactly():
    # Cloth with a background hole holding a cloth island holding an outer-edge dot, a collar
    # ring whose middle shows cloth and background, and one-pixel parts: each hole must come
    # back as a later polygon of what shows through it.
    label = np.zeros((40, 50), np.uint8)
    label[2:38, 2:48] = 3
    label[8:30, 8:30] = 0
    label[12:26, 12:26] = 3
    label[17:20, 17:20] = 1
    label[4:20, 32:46] = 2
    label[8:16, 36:42] = 3
    label[10:12, 38:40] = 0
    label[4, 32:46] = 1
    label[36, 4] = 1
    label[0, 0] = 2
    shapes = fc.label_shapes(label)
    assert fc.check_round_trip(shapes, label) == 0
    assert {s["label"] for s in shapes} == {"cloth", "background", "outer_edge", "inner_edge"}
    assert all(len(s["points"]) >= 3 for s in shapes)


def test_bad_n_list_names_the_flag(tmp_path):
    with pytest.raises(ValueError, match="--n: 5 frames"):
        fc.main(["--out", str(tmp_path), "--n", "0,5", "--train-frames", "2"])
    with pytest.raises(ValueError, match="--n: expected non-negative"):
        fc.main(["--out", str(tmp_path), "--n", "-1"])


def _run(out: Path, capsys) -> dict:
    code = fc.main(["--out", str(out), "--sensor", "wide", "--size", "64", "80",
                    "--drape-steps", "10", "--train-frames", "2", "--test-frames", "2",
                    "--n", "0,2", "--recipe", str(TINY), "--images", "2"])
    assert code == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.slow  # about 40-75 s on the loaded 2-core machine, most of it torch and models
def test_curve_end_to_end_and_resume(tmp_path, capsys):
    out = tmp_path / "curve"
    first = _run(out, capsys)
    assert sorted(map(tuple, first["ran"])) == [(0, "shipped"), (2, "scratch"), (2, "shipped")]
    lines = (out / "rows.jsonl").read_text().splitlines()
    budget, *rows = [json.loads(line) for line in lines]
    assert budget["images"] == 2 and budget["machine"]["threads"] == 1
    by_key = {(r["N"], r["init"]): r for r in rows}
    assert set(by_key) == {(0, "shipped"), (2, "shipped"), (2, "scratch")}
    for (n, _), r in by_key.items():
        assert set(r["iou"]) == set(fc.CLASSES)
        assert 0.0 <= r["miou"] <= 1.0 and r["scored_at"] == "frame"
        # The shipped model is a metric-view one: its views are scored too; the tiny
        # recipe's frame-mode runs have no views.
        assert (r["view"] is not None) == fc.records_view(Path(r["checkpoint"]))
        assert r["two_grasps"]["n"] == 2 and r["trial_success"]["n"] == 2
        lo, hi = r["trial_success"]["ci95"]
        assert 0.0 <= lo <= r["trial_success"]["rate"] <= hi <= 1.0
        assert r["machine"]["cpu"]
        # N frames: one epoch of the tiny recipe's batch of 2; N = 0 trains nothing.
        assert (r["epochs"], r["images"]) == ((1, 2) if n else (0, 0))
        assert (r["finetune_seconds"] > 0) == (n > 0)
    # The whole user path: the LabelMe folders converted, the runs' last.pt scored.
    assert (out / "data" / "train2" / "label" / "0001.png").is_file()
    assert (out / "data" / "heldout" / "test.txt").read_text().split() == ["0000", "0001"]
    assert by_key[(2, "scratch")]["checkpoint"].endswith("scratch2/last.pt")
    last = out / "runs" / "scratch2" / "last.pt"
    stamp = last.stat().st_mtime_ns

    # A re-run skips every finished row and trains nothing.
    again = _run(out, capsys)
    assert again["ran"] == [] and len(again["skipped"]) == 3
    assert (out / "rows.jsonl").read_text().splitlines() == lines
    # A row lost after its run finished (cut off while scoring): scored again, not retrained,
    # and its fine-tune time is the run's, not the re-run's.
    (out / "rows.jsonl").write_text("\n".join(
        line for line in lines if json.loads(line).get("init") != "scratch") + "\n")
    third = _run(out, capsys)
    assert third["ran"] == [[2, "scratch"]]
    assert last.stat().st_mtime_ns == stamp
    redone = json.loads((out / "rows.jsonl").read_text().splitlines()[-1])
    assert redone["finetune_seconds"] == by_key[(2, "scratch")]["finetune_seconds"]

    # Rows written before frames were scored (view scores only) are rescored in place on the
    # next run, not retrained: the frame scores come back, the view ones are kept.
    rows_now = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    legacy = [r if "N" not in r else {k: v for k, v in r.items()
                                      if k not in ("scored_at", "view", "no_garment")}
              for r in rows_now]
    for r in legacy:
        if r.get("N") == 0:
            r["miou"] = -1.0  # what a stale row held is replaced
    (out / "rows.jsonl").write_text("".join(json.dumps(r) + "\n" for r in legacy))
    fourth = _run(out, capsys)
    assert fourth["ran"] == [] and last.stat().st_mtime_ns == stamp
    upgraded = [json.loads(line) for line in (out / "rows.jsonl").read_text().splitlines()]
    assert [r.get("scored_at") for r in upgraded if "N" in r] == ["frame"] * 3
    assert {(r["N"], r["init"]): r["miou"] for r in upgraded if "N" in r} == {
        (r["N"], r["init"]): r["miou"] for r in rows_now if "N" in r}

    docs = tmp_path / "docs" / "finetune.md"
    docs.parent.mkdir()
    docs.write_text("# Fine-tuning\n\nText above.\n")
    for _ in range(2):  # the second report replaces the first section, never appends another
        assert fc.main(["--out", str(out), "--report", "--docs", str(docs)]) == 0
    text = docs.read_text()
    assert text.startswith("# Fine-tuning\n\nText above.\n")
    assert text.count(fc.REPORT_BEGIN) == 1
    assert "| 2 | scratch |" in text and "| 0 | shipped |" in text
    assert (tmp_path / "docs" / "img" / "finetune_curve.svg").read_text().startswith("<svg")
