"""``python -m bench.detector``: its scenes come from the split asked for, its JSON rows add up."""

from __future__ import annotations

import json

from bench.detector import main, scene_specs


def test_the_default_split_is_the_held_out_one():
    specs = scene_specs("held_out", None, [2])
    assert specs and all(s.split == "held_out" for s in specs)
    assert [s.name for s in scene_specs("presets", ["olea"], [2, 3])] == ["olea-s2-lab-d405", "olea-s3-lab-d405"]


def test_json_rows_per_stage_and_kind(capsys, tmp_path):
    assert main(["--split", "presets", "--plants", "olea", "--seeds", "2", "--views", "3", "--json",
                 "--gallery", str(tmp_path)]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {(r["plant"], r["stage"]) for r in rows} == {(p, s) for p in ("olea", "all") for s in ("frame", "fused")}
    for plant in ("olea", "all"):
        for stage in ("frame", "fused"):
            sel = {r["kind"]: r for r in rows if r["plant"] == plant and r["stage"] == stage}
            assert sum(sel[k]["truth"] for k in sel if k != "all") == sel["all"]["truth"]
            for r in sel.values():
                assert r["found"] <= r["truth"]
                assert r["precision"] is None or 0 <= r["precision"] <= 1
    assert (tmp_path / "olea-s2-lab-d405-gallery.png").is_file() and (tmp_path / "olea-s2-lab-d405-map.png").is_file()


def test_the_table_has_a_row_per_plant_and_stage(capsys):
    assert main(["--split", "presets", "--plants", "olea", "--seeds", "2", "--views", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = next(i for i, line in enumerate(lines) if line.split()[:2] == ["plant", "stage"])
    assert "all P/R" in lines[head] and set(lines[head + 1]) <= {"-", " "}
    body = [line.split() for line in lines[head + 2:]]
    assert [r[:2] for r in body] == [["olea", "frame"], ["olea", "fused"], ["all", "frame"], ["all", "fused"]]
    assert all(len(r) == len(lines[head].split()) - 5 for r in body)  # every kind's cell, "P/R" titles counted
