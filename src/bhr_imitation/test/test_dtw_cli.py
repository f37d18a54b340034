"""``bhr dtw FILE...`` through its argparse wiring: table, JSON, CSV, and clear failures."""

from __future__ import annotations

import argparse
import csv
import json

import numpy as np
import pytest

from bhr_imitation.cli import add_dtw_parser, main
from bhr_imitation.demos import write_demos


def run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="bhr")
    add_dtw_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    return write_demos(tmp_path_factory.mktemp("demos"), seed=11, fps=30.0)


def test_matrix_printed_and_written(demo_files, tmp_path, capsys):
    out_json, out_csv = tmp_path / "dtw.json", tmp_path / "dtw.csv"
    code = run(["dtw", *map(str, demo_files), "--scale", "cm", "--json", str(out_json), "--csv", str(out_csv)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "push" in printed and "lift-right" in printed and "zscore" in printed
    report = json.loads(out_json.read_text())
    assert report["labels"] == ["push", "pull", "lift-left", "lift-right"]
    matrix = np.array(report["matrix"])
    np.testing.assert_array_equal(np.diag(matrix), 0.0)
    np.testing.assert_allclose(matrix, matrix.T)
    assert report["period_s"] == 0.125 and report["hands"] == "both"
    rows = list(csv.reader(out_csv.open()))
    assert rows[0] == ["", *report["labels"]]
    np.testing.assert_allclose(np.array([r[1:] for r in rows[1:]], float), matrix, atol=1e-6)


def test_options_change_the_comparison(demo_files, tmp_path):
    out = tmp_path / "right.json"
    files = list(map(str, demo_files[2:]))
    assert (
        run(["dtw", *files, "--hands", "right", "--normalisation", "none", "--period", "0.25", "--json", str(out)]) == 0
    )
    report = json.loads(out.read_text())
    assert report["hands"] == "right" and report["normalisation"] == "none"
    assert report["samples"][0] < 20  # about 3 s at 0.25 s per sample
    assert main(["dtw", *files, "--method", "reference", "--body-frame", "first", "--scope", "series"]) == 0
    level, tilted = tmp_path / "level.json", tmp_path / "tilted.json"
    assert run(["dtw", *files, "--json", str(level)]) == 0
    assert run(["dtw", *files, "--view-tilt-deg", "45", "--json", str(tilted)]) == 0
    assert json.loads(level.read_text())["matrix"] != json.loads(tilted.read_text())["matrix"]


def test_malformed_file_gives_its_error_and_exit_1(demo_files, tmp_path, capsys):
    bad = tmp_path / "broken.bvh"
    bad.write_text(demo_files[0].read_text().replace("CHANNELS 3 Zrotation", "CHANNELS 3 Qrotation", 1))
    assert run(["dtw", str(demo_files[1]), str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"bhr dtw: {bad}:") and "bad channel name 'Qrotation'" in err
    assert run(["dtw", str(tmp_path / "missing.bvh")]) == 1
    assert "no such file" in capsys.readouterr().err


def test_file_without_hands_lists_its_joints(tmp_path, capsys):
    path = tmp_path / "stick.bvh"
    path.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n"
        "  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n0 0 0\n"
    )
    assert run(["dtw", str(path)]) == 1
    assert "its joints are: Hips" in capsys.readouterr().err


def test_bad_option_values_are_refused(demo_files):
    with pytest.raises(SystemExit):
        run(["dtw", str(demo_files[0]), "--period", "-1"])
    with pytest.raises(SystemExit):
        run(["dtw", str(demo_files[0]), "--scale", "parsec"])
    with pytest.raises(SystemExit):
        run(["dtw", str(demo_files[0]), "--view-tilt-deg", "95"])


@pytest.mark.parametrize("period", ["1e-9", "0.0001", "nan", "inf", "100"])
def test_implausible_periods_are_refused_before_any_work(demo_files, period, capsys):
    with pytest.raises(SystemExit) as info:
        run(["dtw", str(demo_files[0]), "--period", period])
    assert info.value.code == 2
    assert "--period" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--json", "--csv"])
def test_an_output_that_cannot_be_written_is_said_before_the_work(demo_files, tmp_path, option, capsys):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    for target, words in ((tmp_path, "is a folder"), (a_file / "out.json", "is not a folder")):
        assert run(["dtw", *map(str, demo_files), option, str(target)]) == 1
        captured = capsys.readouterr()
        assert captured.err.startswith(f"bhr dtw: {option} ") and words in captured.err, captured.err
        assert len(captured.err.strip().splitlines()) == 1, captured.err
        assert captured.out == "", "refused before the matrix was computed and printed"
        assert "Traceback" not in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"], "no partial output left behind"
