import json

from training.experiments import experiments_report, measure


def _results(acc: float, auc: float | None = None) -> dict:
    out = {"full_part": {"accuracy": acc}, "object_class_vote": {"accuracy": acc + 0.05}}
    if auc is not None:
        summary = {"auc": auc, "share_under_10": auc / 2}
        out["rotation"] = {"parts": summary, "objects": {"auc": auc + 0.1, "share_under_10": 0.5}}
        out["rotation"]["symmetry_aware"] = {"parts": {"auc": auc + 0.05, "share_under_10": 0.6}, "objects": summary}
    return out


def test_measure_reads_accuracies_and_rotation():
    r = _results(0.8, auc=0.7)
    assert measure(r, "full_part") == 0.8
    assert measure(r, "rotation_auc") == 0.7
    assert measure(r, "rotation_under_10") == 0.35
    assert measure(r, "rotation_auc_objects") == 0.7 + 0.1
    assert measure(r, "rotation_auc_sym") == 0.7 + 0.05
    assert measure(r, "rotation_under_10_objects_sym") == 0.35
    assert measure(r, "reduced_part") is None
    assert measure(_results(0.8), "rotation_auc") is None


def test_report_puts_ours_beside_the_paper(tmp_path):
    run = tmp_path / "exp-full-mask" / "eval"
    run.mkdir(parents=True)
    (run / "results.json").write_text(json.dumps(_results(0.9)))
    best = tmp_path / "best.json"
    best.write_text(json.dumps(_results(0.95, auc=0.9)))
    clean = tmp_path / "exp-full-mask" / "eval-clean"
    clean.mkdir()
    (clean / "results.json").write_text(json.dumps(_results(0.97)))
    table = experiments_report(tmp_path, best)
    assert "| full part, mask only | 90.0% | 97.0% | 82.3% | `exp-full-mask` |" in table
    assert "| reduced part, mask only | not run | not run | 85.4% |" in table
    assert "| full part | 95.0% | not run |" in table
    assert "| rotation AUC, binned (per part) | 90.0% | not run |" in table
    assert "| rotation AUC, symmetry-aware (per part) | 95.0% | not run |" in table
