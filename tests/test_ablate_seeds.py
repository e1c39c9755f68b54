"""scripts/ablate.py --seeds: seeded run names, the data config's place, mean ± std, the criterion."""

from pathlib import Path

import pytest
import torch

from _scripts import load_script

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ablate():
    return load_script("scripts/ablate.py", "ablate_script_seeds")


def test_data_config_is_merged_after_the_eval_preset(ablate, tmp_path):
    data = tmp_path / "data.yaml"
    data.write_text("data:\n  synthetic:\n    eval_frames: 11\n    degraded_prob: 0.5\n")
    cfg = ablate.compose_config(
        ROOT / "configs" / "ablation" / "buffer_ppm.yaml", base=ROOT / "configs" / "train" / "synthetic.yaml",
        eval_config=ROOT / "configs" / "eval" / "synthetic_protocol.yaml", out_dir=tmp_path, steps=3,
        data_config=data, extra=["train.seed=2"], name="buffer_ppm_seed2",
    )
    # the eval preset re-includes the default data config; the ablation's data still wins
    assert cfg.data.synthetic.eval_frames == 11 and cfg.data.synthetic.degraded_prob == 0.5
    assert cfg.train.seed == 2 and cfg.run.name == "buffer_ppm_seed2"


def test_dry_run_names_one_run_per_seed(ablate, capsys):
    ablate.main([str(ROOT / "configs" / "ablation" / "buffer_none.yaml"), "--seeds", "2", "--dry-run"])
    text = capsys.readouterr().out
    assert "# buffer_none_seed0 (train.seed=0)" in text and "# buffer_none_seed1 (train.seed=1)" in text


def _row(config, seed, epe, tepe, deg):
    return {"config": config, "seed": seed, "memory_eval": {"1/4": {"alpha": 0.1 * seed, "share": 0.0, "entropy": 0.5}},
            "metrics": {"disp_epe_mean": epe, "disp_temp_epe_mean": tepe, "disp_epe_degraded_mean": deg},
            "params_m": 1.0 if seed == 0 else None, "ms_per_frame": 10.0 if seed == 0 else None}


def test_mean_std_groups_and_criterion(ablate):
    assert ablate.mean_std([1.0, 2.0, 3.0]) == (2.0, 1.0)
    assert ablate.mean_std([4.0]) == (4.0, 0.0)
    rows = [_row("buffer_none", s, 2.0 + s, 1.0 + 0.01 * s, 3.0) for s in range(3)]
    rows += [_row("buffer_ppm", s, 1.0, 0.9 + 0.01 * s, 2.9 + 0.1 * s) for s in range(3)]
    groups = ablate.group_seeds(rows)
    assert [g["config"] for g in groups] == ["buffer_none", "buffer_ppm"]
    none, ppm = groups
    assert none["stats"]["disp_epe_mean"] == (3.0, 1.0) and none["seeds"] == [0, 1, 2]
    assert none["ms_per_frame"] == 10.0 and none["memory"]["1/4"]["alpha"] == pytest.approx((0.1, 0.1))
    checks = {c["metric"]: c for c in ablate.criterion(groups, "buffer_none")}
    # TEPE: 1.01 - 0.91 = 0.10 > 2 * 0.01; degraded EPE: 3.0 - 3.0 = 0 < 2 * 0.1
    assert checks["TEPE"]["passes"] and checks["TEPE"]["gain"] == pytest.approx(0.10)
    assert not checks["EPE deg."]["passes"] and checks["EPE deg."]["twice_max_std"] == pytest.approx(0.2)
    assert ablate.criterion(groups, "missing") == []
    table = ablate.format_seeded_table(groups, zero_tepe=0.4).splitlines()
    assert table[0].startswith("| config | seeds | EPE | EPE deg. | TEPE | δt1px |")
    assert table[2].startswith("| buffer_none | 3 | 3.000 ± 1.000 | 3.000 ± 0.000 | 1.010 ± 0.010 |")
    assert table[-1].startswith("| zero prediction | – | – | – | 0.400 |")
    assert "yes" in ablate.format_criterion(list(checks.values()))


def test_combine_merges_runs_split_over_processes(ablate, tmp_path, capsys):
    import json

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "ablation.json").write_text(json.dumps(
        [{**_row("buffer_none", s, 2.0, 1.0 + 0.01 * s, 3.0), "steps": 5} for s in range(3)]))
    (b / "ablation.json").write_text(json.dumps(
        [{**_row("buffer_ppm", s, 1.0, 0.9 + 0.01 * s, 2.9), "steps": 5} for s in range(3)]))
    rows = ablate.main(["--combine", str(a), str(b), "--out", str(tmp_path / "all")])
    assert [r["config"] for r in rows] == ["buffer_none"] * 3 + ["buffer_ppm"] * 3
    report = json.loads((tmp_path / "all" / "ablation_seeds.json").read_text())
    assert report["seeds"] == 3 and report["steps"] == 5
    assert {c["metric"]: c["passes"] for c in report["criterion"]} == {"TEPE": True, "EPE deg.": True}
    assert "| buffer_ppm | 3 |" in (tmp_path / "all" / "ablation.md").read_text()
    assert "buffer_ppm vs buffer_none, TEPE" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="not found"):
        ablate.main(["--combine", str(tmp_path / "missing"), "--out", str(tmp_path / "x")])
    with pytest.raises(SystemExit):
        ablate.main([])  # neither configs nor --combine: a usage error


def test_combine_reads_each_runs_evaluation_and_derives_the_dropout_gap(ablate, tmp_path):
    """A run evaluated again (its eval/result_eval.json) updates the combined table; drop. − clean
    is each run's dropout EPE minus its clean-frame EPE, paired by seed like the rest."""
    import json

    rows = []
    for config, gap in (("blind", 1.0), ("blind_ppm", 0.25)):
        for s in range(3):
            run = tmp_path / f"{config}_seed{s}"
            (run / "eval").mkdir(parents=True)
            fresh = {"disp_epe_mean": 2.0, "disp_epe_clean_mean": 2.0 + 0.1 * s,
                     "disp_epe_dropout_mean": 2.0 + 0.1 * s + gap}
            memory = {"1/4": {"alpha": 0.5, "share": 0.1, "entropy": 0.4}}
            (run / "eval" / "result_eval.json").write_text(json.dumps({"aggregate": fresh, "memory": memory}))
            rows.append({**_row(config, s, 9.0, 9.0, 9.0), "run_dir": str(run), "steps": 5})
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "ablation.json").write_text(json.dumps(rows))
    combined = ablate.combine_runs([tmp_path / "old"])
    assert [r["metrics"]["disp_epe_mean"] for r in combined] == [2.0] * 6  # not the stale 9.0
    assert combined[4]["metrics"][ablate.GAP_KEY] == pytest.approx(0.25)
    assert combined[0]["memory_eval"]["1/4"]["alpha"] == 0.5  # the read-out statistics too
    paired = {c["metric"]: c for c in ablate.paired_differences(combined, "blind")}
    assert paired["drop. − clean"]["differences"] == pytest.approx([0.75] * 3)
    assert paired["drop. − clean"]["excludes_zero"]
    header = ablate.format_seeded_table(ablate.group_seeds(combined)).splitlines()[0]
    assert "| EPE clean | drop. − clean |" in header
    assert ablate._pm((0.5, 0.25), "{:+.3f}") == "+0.500 ± 0.250"
    assert ablate.with_gap({"disp_epe_dropout_mean": 1.0}) == {"disp_epe_dropout_mean": 1.0}


def test_reevaluate_scores_each_finished_run_again_with_its_stored_config(ablate, tmp_path):
    import json

    from omegaconf import OmegaConf

    from ppmstereo.checkpoint import save_checkpoint
    from ppmstereo.config import load_config
    from ppmstereo.networks import build_model

    cfg = load_config(str(ROOT / "configs" / "train" / "synthetic.yaml"), [
        "data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_test=2",
        "data.synthetic.eval_frames=6", "data.synthetic.degraded_prob=0.0", "data.synthetic.dropout_prob=0.5",
        "eval.iters=2", "eval.kernel_size=6", "eval.device=cpu", "eval.baselines=false", "train.steps=5"])
    torch.manual_seed(0)
    run = tmp_path / "out" / "buffer_ppm_seed0"
    save_checkpoint(run / "checkpoints" / "last.pt", {
        "config": OmegaConf.to_container(cfg), "model": build_model(cfg.model).state_dict(), "step": 5})
    stale = {**_row("buffer_ppm", 0, 9.0, 9.0, 9.0), "run_dir": str(run), "steps": 5}
    (tmp_path / "out" / "ablation.json").write_text(json.dumps([stale]))
    rows = ablate.main(["--combine", str(tmp_path / "out"), "--reevaluate", "--out", str(tmp_path / "all")])
    saved = json.loads((run / "eval" / "result_eval.json").read_text())["aggregate"]
    assert rows[0]["metrics"]["disp_epe_mean"] == saved["disp_epe_mean"] != 9.0
    assert rows[0]["metrics"][ablate.GAP_KEY] == pytest.approx(
        saved["disp_epe_dropout_mean"] - saved["disp_epe_clean_mean"])
    with pytest.raises(SystemExit):
        ablate.main(["--reevaluate", str(ROOT / "configs" / "ablation" / "buffer_ppm.yaml")])


def test_alpha_column_runs_coarse_to_fine(ablate):
    row = _row("buffer_ppm", 0, 1.0, 1.0, 1.0)
    row["memory_eval"] = {"1/4": {"alpha": 0.4, "share": 0.0, "entropy": 0.5},
                          "1/16": {"alpha": 0.16, "share": 0.0, "entropy": 0.5},
                          "1/8": {"alpha": 0.8, "share": 0.0, "entropy": 0.5}}
    (group,) = ablate.group_seeds([row])
    assert list(group["memory"]) == ["1/16", "1/8", "1/4"]
    assert "| 0.160, 0.800, 0.400 |" in ablate.format_seeded_table([group])


def test_paired_t_interval_on_hand_made_numbers(ablate):
    # differences 0.1, 0.2, 0.05: mean 0.11667, sd 0.076376, se 0.044096, t(0.975, 2) = 4.302653
    mean, low, high = ablate.paired_t_interval([0.1, 0.2, 0.05])
    assert mean == pytest.approx(0.116667, abs=1e-6)
    assert (high - mean) == pytest.approx(4.302653 * 0.076376 / 3 ** 0.5, rel=1e-5)
    assert low < 0 < high
    assert ablate.paired_t_interval([0.1])[1] != ablate.paired_t_interval([0.1])[1]  # NaN for n = 1


def test_paired_differences_pair_by_seed(ablate, tmp_path):
    rows = [_row("buffer_none", s, 1.0, t, 2.0) for s, t in enumerate([1.0, 1.2, 1.1])]
    rows += [_row("buffer_ppm", s, 1.0, t, 1.5) for s, t in zip([2, 0, 1], [1.05, 0.9, 1.0])]
    paired = {c["metric"]: c for c in ablate.paired_differences(rows, "buffer_none")}
    assert paired["TEPE"]["differences"] == pytest.approx([0.1, 0.2, 0.05])
    assert not paired["TEPE"]["excludes_zero"]
    assert paired["EPE deg."]["mean"] == pytest.approx(0.5)  # constant 0.5: sd 0, the interval is that point
    table = ablate.write_report(rows, tmp_path, seeded=True, reference="buffer_none", steps=1, seeds=3)
    assert "95 % Student-t interval" in table and "excludes 0: no" in table


def test_dropout_columns_and_alpha_gradient_appear_with_the_probe(ablate):
    rows = []
    for config, drop in (("buffer_none", 4.0), ("buffer_ppm", 3.0)):
        for s in range(3):
            row = _row(config, s, 2.0, 1.0, 3.0)
            row["metrics"]["disp_epe_dropout_mean"] = drop + 0.1 * s
            row["alpha_grad"] = {"1/4": {"consistency": 0.5 + 0.1 * s}} if config == "buffer_ppm" else {}
            rows.append(row)
    groups = ablate.group_seeds(rows)
    table = ablate.format_seeded_table(groups).splitlines()
    assert "| EPE drop. |" in table[0] and "TEPE drop." not in table[0]  # only the keys present
    assert "α-grad sign consistency" in table[0] and "| 0.60 |" in table[3]
    paired = {c["metric"]: c for c in ablate.paired_differences(rows, "buffer_none")}
    assert paired["EPE drop."]["mean"] == pytest.approx(1.0) and "TEPE drop." not in paired
    plain = ablate.format_seeded_table(ablate.group_seeds([_row("buffer_none", 0, 1.0, 1.0, 1.0)]))
    assert "drop." not in plain and "α-grad" not in plain


def test_a_run_stopped_early_does_not_enter_the_table(ablate, tmp_path):
    from ppmstereo.checkpoint import save_checkpoint

    path = tmp_path / "last.pt"
    save_checkpoint(path, {"config": {}, "model": {}, "step": 18})
    with pytest.raises(SystemExit, match="stopped at step 18 of 200"):
        ablate.require_finished(path, 200)
    ablate.require_finished(path, 18)
