"""tools/pytest_cpu.py: the per-test CPU report adds what the records say, file by file."""

import json

import pytest_cpu


def test_report_sums_by_file_and_orders_by_cpu(tmp_path):
    rows = [
        {"id": "tests/a.py::t1", "self_s": 1.0, "children_s": 4.0, "wall_s": 6.0},
        {"id": "tests/b.py::t2", "self_s": 3.0, "children_s": 0.0, "wall_s": 3.5},
        {"id": "tests/a.py::t3", "self_s": 0.5, "children_s": 0.0, "wall_s": 0.6},
    ]
    for k, r in enumerate(rows):  # two processes' files
        with open(tmp_path / f"{k % 2}.jsonl", "a") as f:
            f.write(json.dumps(r) + "\n")
    text = pytest_cpu.report(tmp_path, top=5)
    assert text.splitlines()[0] == ("3 tests, CPU 8.5 s (in pytest 4.5 s, in its children 4.0 s)")
    by_file = text.split("by file:")[1].split("by test")[0].split()
    assert by_file[:6] == ["5.5", "s", "tests/a.py", "3.0", "s", "tests/b.py"]
    tests = [line.split()[-1] for line in text.split("wall):")[1].strip().splitlines()]
    assert tests == ["tests/a.py::t1", "tests/b.py::t2", "tests/a.py::t3"]


def test_cli_refuses_a_missing_directory(tmp_path, capsys):
    assert pytest_cpu.main([str(tmp_path / "none")]) == 2
    assert "not a directory" in capsys.readouterr().err
