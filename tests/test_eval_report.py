"""``comet-tracker report``: scores, attribute and size tables, plots and bad-input errors."""
from __future__ import annotations

import csv
import io
import json

import cv2
import numpy as np
import pytest

from comet_tracker.cli import main
from comet_tracker.data.sequence import Sequence
from comet_tracker.eval.metrics import SIZE_ERROR_KEYS, sequence_curves
from comet_tracker.eval.report import attribute_names, build_report, score_tracker
from comet_tracker.eval.results import ResultFileWarning

RATE_KEYS = ("precision", "norm_precision", "success_rate", "auc")
SIZE_COUNT_KEYS = ("size_frames", "size_invalid_frames", "size_missing_frames")
LOG2 = float(np.log(2.0))


def _gt(n: int, size: float, x0: float = 50.0) -> np.ndarray:
    i = np.arange(n, dtype=float)
    return np.stack([x0 + 2 * i, 40 + i, np.full(n, size), np.full(n, size)], axis=1)


def _sequences() -> list[Sequence]:
    specs = [("s1", 10, 10.0, {"SV": True, "BC": True}), ("s2", 20, 20.0, {"SV": True, "class": "car"}),
             ("s3", 8, 40.0, {"BC": False, "LR": True})]
    return [Sequence(name=n, frames=[], boxes=_gt(k, sz), num_frames=k, attributes=a) for n, k, sz, a in specs]


def _shift_odd(gt: np.ndarray, dx: float = 30.0) -> np.ndarray:
    out = gt.copy()
    out[1::2, 0] += dx
    return out


def _write(path, rows, sep=","):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(sep.join(f"{v:g}" for v in r) + "\n" for r in rows))


def _results(tmp_path):
    """Two trackers: 'perfect' (= GT, comma) and 'shifted' (mixed delimiters, got10k layout for s3)."""
    seqs = {s.name: s for s in _sequences()}
    res = tmp_path / "results"
    for s in seqs.values():
        _write(res / "perfect" / f"{s.name}.txt", s.boxes)
    _write(res / "shifted" / "s1.txt", _shift_odd(seqs["s1"].boxes), "\t")
    _write(res / "shifted" / "s2.txt", _shift_odd(seqs["s2"].boxes), " ")
    _write(res / "shifted" / "s3" / "s3_001.txt", seqs["s3"].boxes)
    run2 = seqs["s3"].boxes.copy()
    run2[1:, 0] += 30
    _write(res / "shifted" / "s3" / "s3_002.txt", run2)
    (res / "shifted" / "s1_time.txt").write_text("0.5\n" + "0.1\n" * 9)
    return res


def test_scores_match_direct_metric_computation(tmp_path):
    res = _results(tmp_path)
    seqs = _sequences()
    score = score_tracker(res / "shifted", seqs, dataset="uavdt")
    p1 = sequence_curves(_shift_odd(seqs[0].boxes), seqs[0].boxes).precision_score
    assert p1 == 0.5 and score.sequences["s1"].curves.precision_score == 0.5
    assert score.sequences["s2"].curves.precision_score == 0.5
    # s3: run 1 perfect (8/8), run 2 right only on the init frame (1/8): mean over runs
    assert score.sequences["s3"].runs == 2
    assert score.sequences["s3"].curves.precision_score == pytest.approx((1 + 1 / 8) / 2)
    assert score.overall.precision_score == pytest.approx((0.5 + 0.5 + 0.5625) / 3)
    # row 0 (0.5 s) is the initialisation: not in the frame rate, reported as init_ms
    assert score.sequences["s1"].fps == pytest.approx(9 / 0.9)
    assert score.sequences["s1"].init_ms == pytest.approx(500.0) and score.init_ms == pytest.approx(500.0)
    assert score.sequences["s2"].fps is None and score.fps == pytest.approx(9 / 0.9)
    assert score.sequences["s2"].init_ms is None and score.startup_s is None


def test_report_files_tables_and_metrics_schema(tmp_path):
    res = _results(tmp_path)
    seqs = _sequences()
    out = tmp_path / "out"
    rep = build_report(res, seqs, dataset="uavdt", output=out)
    for t in ("perfect", "shifted"):
        m = json.loads((out / t / "metrics.json").read_text())
        assert m["tracker"] == t and m["dataset"] == "uavdt"
        assert set(m["sequences"]) == {"s1", "s2", "s3"}
        for block in [m["overall"], *m["sequences"].values()]:
            assert set(RATE_KEYS) | {"fps", "frames"} <= set(block)
            assert all(0.0 <= block[k] <= 1.0 for k in RATE_KEYS)
        assert m["overall"]["frames"] == 38
        assert len(m["curves"]["success"]) == 21 and len(m["curves"]["precision"]) == 51
    perfect = json.loads((out / "perfect" / "metrics.json").read_text())["overall"]
    assert perfect["precision"] == 1.0 and perfect["success_rate"] == 1.0
    # box sizes: exact boxes (and 'shifted' only moves them) have no size error on any frame
    for t in ("perfect", "shifted"):
        m = json.loads((out / t / "metrics.json").read_text())
        for block in [m["overall"], *m["sequences"].values()]:
            assert all(block[k] == pytest.approx(0.0, abs=1e-6) for k in SIZE_ERROR_KEYS)
        assert m["overall"]["size_sequences"] == 3 and m["overall"]["size_skipped_sequences"] == 0
        assert m["overall"]["size_frames"] == (10 + 20 + 2 * 8 if t == "shifted" else 38)
    assert perfect["auc"] == pytest.approx(20 / 21)  # IoU 1 passes every threshold but 1.0
    assert perfect["fps"] is None

    # attribute tables: trackers as rows, Overall then attributes (paper order first) as columns
    assert attribute_names(seqs, "uavdt") == ["BC", "SV", "LR"]
    rows = list(csv.DictReader(io.StringIO((out / "attributes_precision.csv").read_text())))
    assert [r["tracker"] for r in rows] == ["perfect", "shifted"]
    shifted = rows[1]
    assert float(shifted["SV"]) == pytest.approx(0.5)  # s1, s2
    assert float(shifted["BC"]) == pytest.approx(0.5)  # s1 only (s3 has BC false)
    assert float(shifted["LR"]) == pytest.approx(0.5625)
    auc_rows = list(csv.DictReader(io.StringIO((out / "attributes_auc.csv").read_text())))
    assert float(auc_rows[0]["Overall"]) == pytest.approx(20 / 21)
    md = (out / "report.md").read_text()
    assert "| Tracker | Overall | BC (1) | SV (2) | LR (1) |" in md
    assert "**100.0**" in md  # best of a column in bold

    # size table: frames pooled per slice; the two runs of s3 share one vote
    sizes = {(r["tracker"], r["size"]): r for r in csv.DictReader(io.StringIO((out / "sizes.csv").read_text()))}
    assert int(sizes[("shifted", "<16px")]["frames"]) == 10
    assert float(sizes[("shifted", "<16px")]["precision"]) == pytest.approx(0.5)
    assert float(sizes[("shifted", "16-32px")]["precision"]) == pytest.approx(0.5)
    assert float(sizes[("shifted", "32-64px")]["precision"]) == pytest.approx(4.5 / 8)
    assert sizes[("shifted", ">=64px")]["precision"] == ""

    for png in ("success.png", "precision.png", "norm_precision.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {p.name for p in rep["files"]} >= {"report.md", "overall.csv", "sizes.csv", "sequences.csv"}


def test_wrong_row_counts_warn_and_score_as_documented(tmp_path):
    seqs = _sequences()
    d = tmp_path / "r" / "t"
    _write(d / "s1.txt", seqs[0].boxes[:7])  # 3 rows short: those frames fail
    _write(d / "s2.txt", np.concatenate([seqs[1].boxes, seqs[1].boxes[:5]]))  # 5 extra rows: cut
    _write(d / "s3.txt", seqs[2].boxes)
    with pytest.warns(ResultFileWarning) as record:
        score = score_tracker(d, seqs)
    messages = " ".join(str(w.message) for w in record)
    assert "s1.txt: 7 rows for 10 frames" in messages and "s2.txt: 25 rows for 20 frames" in messages
    assert score.sequences["s1"].curves.precision_score == pytest.approx(0.7)
    assert score.sequences["s2"].curves.precision_score == 1.0


def test_non_numeric_cell_is_an_error_with_file_and_line(tmp_path):
    seqs = _sequences()
    d = tmp_path / "r" / "t"
    for s in seqs:
        _write(d / f"{s.name}.txt", s.boxes)
    lines = (d / "s2.txt").read_text().splitlines()
    lines[3] = "55,43,abc,20"
    (d / "s2.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=r"s2\.txt:4: non-numeric cell 'abc'"):
        build_report(tmp_path / "r", seqs)


def test_missing_result_names_the_expected_file(tmp_path):
    seqs = _sequences()
    d = tmp_path / "r" / "t"
    _write(d / "s1.txt", seqs[0].boxes)
    with pytest.raises(FileNotFoundError, match=r"sequence 's2' of tracker 't': expected .*t/s2\.txt"):
        build_report(tmp_path / "r", seqs)
    with pytest.raises(FileNotFoundError, match="results folder not found"):
        build_report(tmp_path / "r", seqs, trackers=["nope"])


def _folder_dataset(root, seqs):
    for s in seqs:
        img = root / s.name / "img"
        img.mkdir(parents=True)
        for i in range(len(s)):
            cv2.imwrite(str(img / f"{i + 1:04d}.png"), np.zeros((4, 4, 3), np.uint8))
        _write(root / s.name / "groundtruth.txt", s.boxes)
        names = [k for k, v in s.attributes.items() if v is True]
        (root / s.name / "attributes.json").write_text(json.dumps(names))


def test_cli_report_on_folder_dataset(tmp_path, capsys):
    res = _results(tmp_path)
    root = tmp_path / "data"
    _folder_dataset(root, _sequences())
    rc = main(["report", "--results", str(res), "--dataset", "folder", "--root", str(root),
               "--trackers", "shifted,perfect"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "shifted" in printed and "P@20" in printed
    assert "Box size" in printed and "Area err. median" in printed and "Area bias" in printed
    assert printed.count("0.000 (x1.00)") >= 2  # both trackers' boxes have exactly the GT size
    rows = list(csv.DictReader(io.StringIO((res / "overall.csv").read_text())))
    assert [r["tracker"] for r in rows] == ["shifted", "perfect"]
    assert (res / "shifted" / "metrics.json").is_file()
    assert main(["report", "--results", str(res), "--dataset", "folder", "--root", str(root),
                 "--sequences", "s1"]) == 0
    assert set(json.loads((res / "perfect" / "metrics.json").read_text())["sequences"]) == {"s1"}


def test_cli_report_bad_roots(tmp_path, capsys):
    res = _results(tmp_path)
    assert main(["report", "--results", str(res), "--dataset", "folder", "--root", str(tmp_path / "none")]) == 1
    assert "dataset root not found" in capsys.readouterr().err
    empty = tmp_path / "empty"
    (empty / "junk").mkdir(parents=True)
    (empty / "junk" / "groundtruth.txt").write_text("1,2,3,4\n")
    assert main(["report", "--results", str(res), "--dataset", "folder", "--root", str(empty)]) == 1
    err = capsys.readouterr().err
    assert "img" in err and "junk" in err  # says which folder was expected where


def _size_results(tmp_path):
    """Tracker 'sizes': s1 at half the GT area, s2 at the GT area but 4x the w/h, s3 only zero widths."""
    seqs = {s.name: s for s in _sequences()}
    d = tmp_path / "results" / "sizes"
    s1 = seqs["s1"].boxes.copy()
    s1[1:, 2:] /= np.sqrt(2.0)  # area / 2, same w/h
    s2 = seqs["s2"].boxes.copy()  # 20 x 20 -> 40 x 10: same area, w/h 4 instead of 1
    s2[1:, 2] = 40.0
    s2[1:, 3] = 10.0
    s3 = seqs["s3"].boxes.copy()
    s3[1:, 2] = 0.0
    _write(d / "s1.txt", s1)
    _write(d / "s2.txt", s2)
    _write(d / "s3.txt", s3)
    return tmp_path / "results"


def test_box_size_errors_in_metrics_json_and_tables(tmp_path):
    res = _size_results(tmp_path)
    out = tmp_path / "out"
    # GOT-10k convention: the init frame is not scored, so s3 has no usable frame at all
    rep = build_report(res, _sequences(), dataset="got10k", output=out)
    text = (out / "sizes" / "metrics.json").read_text()
    assert "NaN" not in text  # strict JSON: a sequence without usable frames is null
    m = json.loads(text)
    s1, s2, s3 = (m["sequences"][n] for n in ("s1", "s2", "s3"))
    # written with %g: 10/sqrt(2) -> 7.07107, so the ratios are exact to ~1e-6
    assert s1["size_log_area_median"] == pytest.approx(LOG2, abs=1e-5)
    assert s1["size_log_area_p90"] == pytest.approx(LOG2, abs=1e-5)
    assert s1["size_log_area_bias"] == pytest.approx(-LOG2, abs=1e-5)  # too small
    assert s1["aspect_error_median"] == pytest.approx(0.0, abs=1e-6)
    assert s2["size_log_area_median"] == 0.0 and s2["size_log_area_bias"] == 0.0
    assert s2["aspect_error_median"] == pytest.approx(np.log(4.0))
    assert [s1["size_frames"], s2["size_frames"], s3["size_frames"]] == [9, 19, 0]
    assert all(s3[k] is None for k in SIZE_ERROR_KEYS)
    assert s3["size_invalid_frames"] == 7 and s3["size_missing_frames"] == 0
    o = m["overall"]
    # mean over the two sequences with usable frames; s3 skipped and counted
    assert o["size_log_area_median"] == pytest.approx(LOG2 / 2, abs=1e-5)
    assert o["size_log_area_p90"] == pytest.approx(LOG2 / 2, abs=1e-5)
    assert o["size_log_area_bias"] == pytest.approx(-LOG2 / 2, abs=1e-5)
    assert o["aspect_error_median"] == pytest.approx(np.log(4.0) / 2, abs=1e-6)
    assert (o["size_sequences"], o["size_skipped_sequences"]) == (2, 1)
    assert (o["size_frames"], o["size_invalid_frames"], o["size_missing_frames"]) == (28, 7, 0)
    assert "size" in m["conventions"]
    # the old keys are all still there
    assert set(RATE_KEYS) | {"fps", "frames", "scored_frames"} <= set(o)

    overall = next(csv.DictReader(io.StringIO((out / "overall.csv").read_text())))
    assert list(overall)[:7] == ["tracker", "precision", "norm_precision", "success_rate", "auc", "fps", "frames"]
    assert float(overall["size_log_area_bias"]) == pytest.approx(-LOG2 / 2, abs=1e-5)
    assert overall["size_skipped_sequences"] == "1" and overall["size_invalid_frames"] == "7"
    seq_rows = {r["sequence"]: r for r in csv.DictReader(io.StringIO((out / "sequences.csv").read_text()))}
    assert float(seq_rows["s1"]["size_log_area_median"]) == pytest.approx(LOG2, abs=1e-5)
    assert float(seq_rows["s2"]["aspect_error_median"]) == pytest.approx(np.log(4.0))
    assert seq_rows["s3"]["size_log_area_median"] == "" and seq_rows["s3"]["size_invalid_frames"] == "7"

    md = rep["tables"]["report.md"]
    assert md == (out / "report.md").read_text()
    size_md = md.split("## Box size\n", 1)[1].split("\n## ", 1)[0]
    assert "negative: boxes too small" in size_md
    row = next(r for r in size_md.splitlines() if r.startswith("| sizes |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells == ["sizes", "0.347 (x1.41)", "0.347 (x1.41)", "-0.347 (x0.71)", "0.693 (x2.00)", "28", "7", "0",
                     "2 (1 skipped: no usable frame)"]
    per_seq = md.split("## Box size per sequence\n", 1)[1]
    assert "| s1 | sizes | 0.693 (x2.00) | 0.693 (x2.00) | -0.693 (x0.50) | 0.000 (x1.00) | 9 | 0 | 0 |" in per_seq
    assert "| s2 | sizes | 0.000 (x1.00) | 0.000 (x1.00) | 0.000 (x1.00) | 1.386 (x4.00) | 19 | 0 | 0 |" in per_seq
    assert "| s3 | sizes | - | - | - | - | 0 | 7 | 0 |" in per_seq


def test_box_size_errors_average_runs_and_skip_runs_without_frames(tmp_path):
    seqs = _sequences()[:1]
    d = tmp_path / "r" / "t"
    dead = seqs[0].boxes.copy()
    dead[1:, 3] = -1.0  # negative heights only
    big = seqs[0].boxes.copy()
    big[1:, 2] *= 2  # twice the area, twice the w/h
    _write(d / "s1" / "s1_001.txt", dead)
    _write(d / "s1" / "s1_002.txt", big)
    score = score_tracker(d, seqs, dataset="got10k")
    z = score.sequences["s1"].size
    assert z.items == 1 and z.skipped == 1  # the run without usable frames is left out of the mean
    assert z.log_area_median == pytest.approx(LOG2) and z.log_area_bias == pytest.approx(LOG2)
    assert z.aspect_median == pytest.approx(LOG2)
    assert (z.frames, z.invalid_frames) == (9, 9)
    assert score.size is not None and score.size.log_area_bias == pytest.approx(LOG2)
    assert (score.size.items, score.size.skipped) == (1, 0)
