import json

import pytest

from tilegen_mi.atomic import atomic_path

from tilegen_mi.checks import parse_seeds

from tilegen_mi.jsonio import write_json


def test_parse_seeds_ranges_and_lists():
    assert parse_seeds("0-7") == list(range(8))
    assert parse_seeds("1,4,10-12") == [1, 4, 10, 11, 12]
    assert parse_seeds(3) == [3]
    assert parse_seeds([5, 6]) == [5, 6]
    with pytest.raises(ValueError):
        parse_seeds("7-3")
    with pytest.raises(ValueError):
        parse_seeds("")


def test_atomic_path_file_and_dir(tmp_path):
    f = tmp_path / "a.json"
    write_json(f, {"x": 1})
    assert json.loads(f.read_text()) == {"x": 1}
    d = tmp_path / "out"
    with atomic_path(d) as tmp:
        tmp.mkdir()
        (tmp / "one.txt").write_text("1")
    assert (d / "one.txt").read_text() == "1"
    # a failing write leaves the previous folder untouched and no temp litter
    with pytest.raises(RuntimeError):
        with atomic_path(d) as tmp:
            tmp.mkdir()
            (tmp / "two.txt").write_text("2")
            raise RuntimeError("boom")
    assert (d / "one.txt").exists() and not (d / "two.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "out"]
    # replacing an existing folder swaps it whole
    with atomic_path(d) as tmp:
        tmp.mkdir()
        (tmp / "three.txt").write_text("3")
    assert sorted(p.name for p in d.iterdir()) == ["three.txt"]
