"""The ``v2p`` command line: the hands table, rendering, retargeting, the main job, help and
name parsing (the error policy on bad input: test_cli_errors.py)."""

from __future__ import annotations

import numpy as np
from PIL import Image

from v2p_envs.cli import main
from v2p_envs.hands import HAND_NAMES


def test_hands_table_lists_every_hand(capsys):
    assert main(["hands"]) == 0
    out = capsys.readouterr().out
    for name in HAND_NAMES:
        assert name in out


def test_render_writes_pictures(tmp_path):
    code = main(["render", "--hand", "xhand", "--task", "place_orange", "-o", str(tmp_path)])
    assert code == 0
    hand_png = tmp_path / "hands" / "xhand.png"
    task_png = tmp_path / "tasks" / "place_orange.png"
    for path in (hand_png, task_png, tmp_path / "hands_contact_sheet.png"):
        assert path.is_file(), path
    img = np.asarray(Image.open(task_png).convert("RGB"), dtype=float)
    assert img.std() > 10  # not a blank frame
    row = Image.open(hand_png)
    assert row.size == (4 * 480, 480 + 20)  # open/closed x two views, each with a label strip


def test_unknown_hand_is_a_clear_error(capsys, tmp_path):
    assert main(["render", "--hand", "robo9000", "--tasks-only", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "robo9000" in err and "xhand" in err


def test_retarget_command_writes_demo_and_strip(tmp_path, capsys):
    import numpy as np

    from v2p_envs.demo import RobotDemo

    rng = np.random.default_rng(0)
    from v2p_envs.human import HumanHand

    theta = np.tile(rng.uniform(0.0, 0.5, size=(1, 15, 3)), (12, 1, 1))
    kp = HumanHand(use_env=False).forward(theta, wrist_pos=np.array([0.0, 0.0, 0.2]))
    np.save(tmp_path / "track.npy", kp)  # a detector-style keypoint track, no MANO parameters
    code = main(["retarget", str(tmp_path / "track.npy"), "--hand", "inspire", "-o",
                 str(tmp_path / "out"), "--strip-frames", "2"])
    assert code == 0
    robot = RobotDemo.load(tmp_path / "out" / "track_inspire.npz")
    assert robot.n_frames == 12 and robot.hand == "inspire"
    assert (tmp_path / "out" / "track_inspire.png").is_file()
    assert "inspire" in capsys.readouterr().out


def test_retarget_command_rejects_bad_keypoints(tmp_path, capsys):
    import numpy as np

    np.save(tmp_path / "bad.npy", np.zeros((5, 20, 3)))
    assert main(["retarget", str(tmp_path / "bad.npy"), "--hand", "xhand"]) == 2
    assert "(T, 21, 3)" in capsys.readouterr().err


def test_main_job_runs_on_the_shipped_data(tmp_path, capsys):
    """The README's first command: pictures, hands table, retargeting of a shipped demo."""
    assert main(["demo", "-o", str(tmp_path), "--train-steps", "0"]) == 0  # training: test_recipes
    assert (tmp_path / "render" / "hands_contact_sheet.png").is_file()
    assert (tmp_path / "render" / "tasks_contact_sheet.png").is_file()
    for hand in HAND_NAMES:
        assert (tmp_path / "retarget" / f"human_gt_{hand}.png").is_file()
    out = capsys.readouterr().out
    assert "Robot hands" in out and "Retargeted" in out


def test_help_and_list(capsys):
    assert main(["--help"]) == 0
    assert main(["refine", "--help"]) == 0
    out = capsys.readouterr().out
    assert "geometric" in out and "physical" in out
    assert main(["list"]) == 0
    assert "V2P/PlaceOrange-XHand-v0" in capsys.readouterr().out


def test_names_are_canonical_and_all_expands():
    from v2p_envs.cli._common import expand, hand_arg, task_arg
    from v2p_envs.tasks import TASK_NAMES

    assert hand_arg()("XHand") == "xhand" and task_arg()("PlaceOrange") == "place_orange"
    assert expand(["xhand", "xhand", "inspire"], HAND_NAMES) == ["xhand", "inspire"]
    assert expand(["xhand", "all"], HAND_NAMES) == list(HAND_NAMES)
    assert expand("all", TASK_NAMES) == list(TASK_NAMES) and expand(None, TASK_NAMES) == []
