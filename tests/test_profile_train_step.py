"""tools/profile_train_step.py: every part of a tiny step is timed once, exclusively (the parts
add up to the step's wall time), and the nested timer subtracts an inner part from its outer."""

import time

from _scripts import load_script

profile = load_script("tools/profile_train_step.py", "profile_train_step_test")
TINY = ["data.synthetic.height=32", "data.synthetic.width=64", "data.synthetic.num_frames=2",
        "data.synthetic.num_train=4", "model.train_iters=2", "train.batch_size=1"]


def test_the_nested_timer_is_exclusive():
    timer = profile.PartTimer()
    with timer.part("backward"):
        time.sleep(0.02)
        with timer.part("optimizer"):
            time.sleep(0.03)
    assert 0.02 <= timer.seconds["backward"] < 0.03 and timer.seconds["optimizer"] >= 0.03


def test_every_part_of_a_tiny_step_is_timed(tmp_path, capsys):
    parts = profile.main(["--steps", "2", "--warmup", "1", "--threads", "1", "--json", str(tmp_path / "p.json"), *TINY])
    assert set(parts) == set(profile.PARTS) and all(ms > 0 for ms in parts.values()), parts
    import json

    saved = json.loads((tmp_path / "p.json").read_text())
    assert abs(sum(parts.values()) - saved["wall_ms"]) < 0.05 * saved["wall_ms"]
    assert "| memory read-out |" in capsys.readouterr().out
    from ppmstereo.correlation.pyramid import RegCorrVolume

    assert RegCorrVolume.lookup.__module__ == "ppmstereo.correlation.pyramid"  # the class patch undone
