"""The ``bhr`` command's error boundary: a bad argument is one clear line, before any work or any file.

Each case runs :func:`bhr_ws.cli.main` in-process (no ROS graph is started: every check here happens before
one would be), and asserts the exit code, the message and that nothing was created.
"""

from __future__ import annotations

import pytest

from bhr_imitation.stage2_inputs import FORWARD_FILES, STAGE2_FILES
from bhr_learning.bags import BagWriter, topic_spec
from bhr_ws.cli import main


def refused(argv: list[str], capsys) -> tuple[int, str]:
    """Run ``bhr argv``; its exit code (argparse's SystemExit included) and stderr."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return code, err


@pytest.fixture
def bag(tmp_path):
    writer = BagWriter(tmp_path / "bag")
    writer.write(writer.add_topic(topic_spec("/chatter", "std_msgs/msg/String")), 1_000, b"\0\1\0\0\1\0\0\0\0\0\0\0")
    writer.close()
    return tmp_path / "bag"


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--rate", "1e-300"], "--rate must be within"),
        (["--rate", "nan"], "--rate must be within"),
        (["--rate", "1e9"], "--rate must be within"),
        (["--clock", "inf"], "--clock must be 0 (off) or within"),
        (["--clock", "1e9"], "--clock must be 0 (off) or within"),
        (["--clock", "-1"], "--clock must be 0 (off) or within"),
        (["--wait-timeout", "nan"], "--wait-timeout must be within"),
        (["--wait-timeout", "1e12"], "--wait-timeout must be within"),
    ],
)
def test_bag_play_refuses_rates_and_clocks_that_would_never_end_or_spin(bag, args, words, capsys):
    code, err = refused(["bag", "play", str(bag), *args], capsys)
    assert code == 1 and err.startswith("bhr bag play: ") and words in err, err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("rtf", ["nan", "inf", "1e6", "0", "-2"])
def test_demo_refuses_an_implausible_rtf_before_creating_the_run_folder(tmp_path, rtf, capsys):
    out = tmp_path / "run"
    code, err = refused(["demo", "--quick", "--out", str(out), "--rtf", rtf], capsys)
    assert (code == 2 and "--rtf" in err and "expected a value within 0.05-8" in err) or "expected a number" in err
    assert not out.exists()


def test_demo_refuses_an_out_that_cannot_be_a_run_folder(tmp_path, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("")
    for out, words in ((a_file, "exists and is not a folder"), (a_file / "run", "is not a writable folder")):
        code, err = refused(["demo", "--quick", "--out", str(out)], capsys)
        assert code == 2 and err.startswith("bhr demo: --out ") and words in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--first", "300"], "expected a value within 0-253"),
        (["--last", "-1"], "expected a value within 0-253"),
        (["--first", "x"], "expected a number"),
        (["--baud", "0"], "expected a value within 9600-3000000"),
        (["--latency", "nan"], "expected a value within 0-1"),
        (["--first", "9", "--last", "3"], "--first 9 is after --last 3"),
    ],
)
def test_ping_arguments_are_checked_before_the_port_is_opened(args, words, capsys):
    code, err = refused(["ping", "--port", "sim", *args], capsys)
    assert code == 2 and words in err, err


TRUNCATED_BVH = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0 0\n  CHANNELS 3 Xposition Yposition Zposition\n"


@pytest.mark.parametrize("command", ["imitate", "demo"])
def test_a_bad_bvh_is_one_line_naming_it_before_any_node_starts(tmp_path, command, capsys):
    bad = tmp_path / "lift.bvh"
    bad.write_text(TRUNCATED_BVH)
    run = tmp_path / "run"
    if command == "imitate":
        run.mkdir()
        for name in STAGE2_FILES + FORWARD_FILES:  # present (the check before any node reads only their names)
            (run / name).write_text("")
        argv = ["imitate", "--run", str(run), "--out", str(tmp_path / "out"), str(bad)]
    else:
        argv = ["demo", "--stage", "3", "--out", str(run), "--bvh", str(bad)]
    code, err = refused(argv, capsys)
    assert code == (1 if command == "imitate" else 2), err
    assert len(err.strip().splitlines()) == 1 and f"{bad}:" in err and "line" in err, err
    # Nothing started: no results folder, no node logs (a graph writes processes/ first).
    expected = ["lift.bvh", "run"] if command == "imitate" else ["lift.bvh"]
    assert sorted(p.name for p in tmp_path.iterdir()) == expected


def test_imitate_names_a_run_folder_without_stage_2_before_any_node_starts(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "ponnet_inverse.json").write_text("{}")
    code, err = refused(["imitate", "--run", str(run), "--out", str(tmp_path / "out")], capsys)
    assert code == 1 and err.startswith(f"bhr imitate: --run {run}: missing stage-2 output "), err
    assert "ponnet_inverse.safetensors" in err and "ponnet_inverse.json," not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("param", "words"),
    [
        ("hidden_weight", "expected NAME=VALUE"),
        ("no_such=1", "not an imitator parameter"),
        ("run_dir=/tmp", "set by bhr imitate's own options"),
        ("rehearsal_rounds=1.5", "rehearsal_rounds: expected int"),
        ("decouple_arms=maybe", "decouple_arms: expected bool"),
    ],
)
def test_imitate_names_a_bad_param_before_any_node_starts(tmp_path, param, words, capsys):
    run = tmp_path / "run"
    run.mkdir()
    for name in STAGE2_FILES + FORWARD_FILES:
        (run / name).write_text("")
    code, err = refused(["imitate", "--run", str(run), "--out", str(tmp_path / "out"), "--param", param], capsys)
    assert code == 1 and err.startswith("bhr imitate: --param") and words in err, err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_imitate_params_are_read_as_the_node_would_take_them():
    from bhr_ws.imitate import parse_params

    values = parse_params(["hidden_weight=0", "rehearsal_rounds=2", "size_map=range", "decouple_arms=false"])
    assert values == {"hidden_weight": 0.0, "rehearsal_rounds": 2, "size_map": "range", "decouple_arms": False}
    assert isinstance(values["hidden_weight"], float)
