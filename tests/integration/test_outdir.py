"""Output safety: a command writes only into a new, empty or its own (marked) folder, never over an input, and
says so before any work (one line, exit status 2)."""
import json

import pytest
import yaml

from skinav_graph.cli import main
from skinav_graph.core.errors import OutputError
from skinav_graph.io.outdir import staged_directory
from skinav_graph.app.loader import write_run_folder
from skinav_graph.io.outdir import MARKER_NAME, check_output_dir, make_output_root, read_marker


@pytest.fixture
def run_dir(small_run, tmp_path):
    return write_run_folder(tmp_path / "run", small_run).parent


def _solve_fails(argv, capsys, *needles):
    assert main(["solve", *argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err                 # one line
    for n in needles:
        assert n in err, err
    return err


def _listing(d):
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def test_solve_into_the_run_folder_is_refused_and_deletes_nothing(run_dir, capsys):
    before = _listing(run_dir)
    _solve_fails([str(run_dir / "run.yaml"), "--out", str(run_dir)], capsys, "is the folder of the input file",
                 "run.yaml")
    cfg = yaml.safe_load((run_dir / "run.yaml").read_text())
    cfg["output"] = {"dir": "."}
    (run_dir / "dot.yaml").write_text(yaml.safe_dump(cfg))
    _solve_fails([str(run_dir / "dot.yaml")], capsys, "is the folder of the input file")
    _solve_fails([str(run_dir / "run.yaml"), "--out", str(run_dir.parent)], capsys, "contains the input file")
    assert _listing(run_dir) == sorted(before + ["dot.yaml"])


def test_foreign_files_file_paths_and_unwritable_places_are_refused(run_dir, tmp_path, capsys):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("years of work")
    _solve_fails([str(run_dir / "run.yaml"), "--out", str(foreign)], capsys, "holds files this program did not write",
                 "thesis.tex")
    assert (foreign / "thesis.tex").read_text() == "years of work"
    a_file = tmp_path / "notes.txt"
    a_file.write_text("x")
    _solve_fails([str(run_dir / "run.yaml"), "--out", str(a_file)], capsys, "is a file, not a folder")
    _solve_fails([str(run_dir / "run.yaml"), "--out", str(a_file / "sub" / "out")], capsys,
                 "lies below", "notes.txt", "which is a file")
    # /proc refuses new folders even to root: the check probes the place for real
    _solve_fails([str(run_dir / "run.yaml"), "--out", "/proc/skinav_out"], capsys, "cannot be written")
    assert a_file.read_text() == "x"


def test_simulate_refuses_foreign_folder_and_marks_its_own(tmp_path, capsys):
    d = tmp_path / "data"
    d.mkdir()
    (d / "keep.csv").write_text("1\n")
    assert main(["simulate", "--scenario", "giant_slalom", "--out", str(d), "--quiet"]) == 2
    assert "holds files this program did not write (keep.csv)" in capsys.readouterr().err
    settings = tmp_path / "sim.yaml"
    settings.write_text("static_duration_s: 5\n")
    assert main(["simulate", "--scenario", "giant_slalom", "--settings", str(settings), "--out", str(tmp_path),
                 "--quiet"]) == 2
    assert "is the folder of the input file" in capsys.readouterr().err


def test_staged_directory_marks_and_replaces_only_its_own_output(tmp_path):
    out = tmp_path / "out"
    with staged_directory(out, command="solve") as stage:
        (stage / "a.txt").write_text("1")
    marker = read_marker(out)
    assert marker["program"] == "skinav_graph" and marker["command"] == "solve"
    assert set(marker) == {"program", "version", "command", "created_utc", "files"} and marker["files"] == ["a.txt"]
    # a second run replaces it whole, after the new content is complete
    with staged_directory(out, command="solve") as stage:
        assert (out / "a.txt").read_text() == "1"         # the old output is still there during the work
        (stage / "b.txt").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MARKER_NAME, "b.txt"]
    # a failed run leaves the previous output untouched and no stage behind
    with pytest.raises(RuntimeError):
        with staged_directory(out, command="solve") as stage:
            (stage / "c.txt").write_text("3")
            raise RuntimeError("solver failed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert (out / "b.txt").exists() and not (out / "c.txt").exists()
    # a folder without the marker is never replaced; an empty one is fine
    (out / MARKER_NAME).unlink()
    with pytest.raises(OutputError, match="did not write"):
        with staged_directory(out) as stage:
            pass
    assert (out / "b.txt").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    with staged_directory(empty, command="simulate") as stage:
        (stage / "x").write_text("")
    assert read_marker(empty)["command"] == "simulate"


def test_a_file_added_to_an_output_is_never_deleted(tmp_path, capsys):
    out = tmp_path / "out"
    with staged_directory(out, command="solve") as stage:
        (stage / "figures").mkdir()
        (stage / "figures" / "map.png").write_text("png")
        (stage / "summary.json").write_text("{}")
    assert read_marker(out)["files"] == ["figures/map.png", "summary.json"]
    (out / "figures" / "my_notes.txt").write_text("the coach's notes")
    with pytest.raises(OutputError, match=r"holds files it did not write \(figures/my_notes.txt\)"):
        with staged_directory(out, command="solve") as stage:
            pass
    assert (out / "figures" / "my_notes.txt").read_text() == "the coach's notes"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]        # no stage left behind
    (out / "figures" / "my_notes.txt").unlink()
    with staged_directory(out, command="solve") as stage:        # the folder is ours again
        (stage / "summary.json").write_text("{}")
    # a nested output with its own marker (the demo's run/ and solution/) is checked on its own
    root = tmp_path / "demo"
    make_output_root(root, "demo")
    with staged_directory(root / "run", command="demo") as stage:
        (stage / "run.yaml").write_text("name: x\n")
    assert check_output_dir(root) == root.resolve()
    (root / "README.txt").write_text("mine")
    with pytest.raises(OutputError, match="did not write"):
        check_output_dir(root)


def test_compare_never_writes_over_a_folder_it_compares(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        with staged_directory(d, command="solve") as stage:
            (stage / "summary.json").write_text("{}")
    before = sorted(p.name for p in a.iterdir())
    assert main(["compare", str(a), str(b), "--out", str(a), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is the folder of the input file" in err and "summary.json" in err
    assert sorted(p.name for p in a.iterdir()) == before


def test_foreign_marker_is_not_ours(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    (d / MARKER_NAME).write_text(json.dumps({"program": "other"}))
    with pytest.raises(OutputError, match="did not write"):
        check_output_dir(d)
    (d / MARKER_NAME).write_text("not json")
    with pytest.raises(OutputError, match="did not write"):
        check_output_dir(d)


def test_output_inside_the_run_folder_is_allowed(run_dir):
    # the default output.dir 'out' lies inside the run folder: replacing it cannot touch an input
    assert check_output_dir(run_dir / "out", inputs=[run_dir / "run.yaml", run_dir / "imu.csv"]) == \
        (run_dir / "out").resolve()
    assert not (run_dir / "out").exists()              # checking creates nothing
    assert not any(p.name.startswith(".skinav_probe") for p in run_dir.iterdir())
