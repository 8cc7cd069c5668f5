"""bench/segmenter's crop rows: the pooled row of a crop and, with --per-scene, one row per scene
(the issue-20 targets hold on every held-out scene, not on their pool)."""

from argparse import Namespace

import bench.segmenter as bench
import services.semantics.segmenter.evaluate as evaluate


def test_per_scene_adds_one_frame_set_per_scene_beside_the_pooled_one(monkeypatch):
    seen = []

    def fake_scene_frames(spec, n_frames, every):
        seen.append(spec.name)
        return [(spec.name, i) for i in range(0, n_frames, every)]

    monkeypatch.setattr(evaluate, "scene_frames", fake_scene_frames)
    args = Namespace(split="held_out", scenes=2, scene_frames=8, every=4, per_scene=True)
    sets = bench._frame_sets(args, "tomato")
    assert [s[0] for s in sets] == ["climb x2", "s100-curtain_striped", "s101-wall25"]
    assert all(split == "held_out" for _, split, _ in sets)
    pooled, first, second = (frames for _, _, frames in sets)
    assert pooled == first + second and len(first) == 2
    assert {name for name, _ in first} == {seen[0]} and {name for name, _ in second} == {seen[1]}
    args.per_scene = False
    assert [s[0] for s in bench._frame_sets(args, "tomato")] == ["climb x2"]


def test_the_flag_reaches_the_run(monkeypatch, capsys):
    seen = {}

    def fake_run(args):
        seen["per_scene"] = args.per_scene
        return []

    monkeypatch.setattr(bench, "run", fake_run)
    assert bench.main(["--plants", "tomato", "--per-scene", "--json"]) == 0
    assert seen["per_scene"] is True and capsys.readouterr().out.strip() == "[]"
