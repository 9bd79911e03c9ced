"""Recipes, the rules classifier and the pass/fail decision; mesh and cloud writers on known shapes."""

import numpy as np
import pytest

from stripeline.edge.laser.export import heightfield_mesh, mesh_volume
from stripeline.edge.laser.scan import HeightMap
from stripeline.edge.learn.classifier import build_classifier
from stripeline.edge.parts.classifier import RulesClassifier, decide
from stripeline.edge.parts.inspect import inspect_heightmap
from stripeline.edge.parts.measure import measure
from stripeline.edge.parts.recipe import Recipe
from stripeline.edge.oneshot.ply import read_ply, write_ply
from stripeline.edge.parts.segment import segment
from stripeline.edge.errors import RecipeError

MEASURED = dict(max_height_mm=20.0, mean_height_mm=18.0, top_range_mm=5.0, slope_deg=10.0, volume_mm3=9000.0,
                footprint_mm2=500.0, centroid_mm=[0.0, 0.0])


def test_default_recipe_holds_paper_classes():
    recipe = Recipe.default()
    rules = build_classifier(recipe)
    for top_range, name in ((0.0, "flat"), (2.99, "flat"), (3.0, "low-slope"), (14.9, "low-slope"), (15.0, "steep-slope"), (40.0, "steep-slope")):
        result = rules.classify(dict(MEASURED, top_range_mm=top_range), None, (0.2, 0.2))
        assert result.class_name == name and result.probability == 1.0 and result.model_id.startswith("rules:")


def test_unknown_class_and_broken_limits_fail(tmp_path):
    path = tmp_path / "r.toml"
    path.write_text('''
name = "t"
[[class]]
name = "tall"
max_height_mm = { min = 15.0 }
[class.limits]
volume_mm3 = { max = 8000.0 }
[[class]]
name = "short"
max_height_mm = { max = 15.0 }
[limits]
footprint_mm2 = { min = 100.0 }
''')
    recipe = Recipe.load(path)
    rules = build_classifier(recipe)
    tall = rules.classify(MEASURED)
    assert tall.class_name == "tall" and decide(recipe, MEASURED, tall) == "fail"  # its class limit on volume
    ok = dict(MEASURED, volume_mm3=7000.0)
    assert decide(recipe, ok, rules.classify(ok)) == "pass"
    tiny = dict(ok, footprint_mm2=50.0)
    assert decide(recipe, tiny, rules.classify(tiny)) == "fail"  # global limit
    recipe2 = Recipe.from_dict({"class": [{"name": "only", "max_height_mm": {"min": 100.0}}]})
    res = build_classifier(recipe2).classify(MEASURED)
    assert res.class_name == "unknown" and decide(recipe2, MEASURED, res) == "fail"


@pytest.mark.parametrize("text, message", [
    ('name = "x"', "at least one"),
    ('[[class]]\nname = "a"\nheight = { max = 1 }', "unknown measurement 'height'"),
    ('[[class]]\nname = "a"\nmax_height_mm = { min = 5, max = 2 }', "min 5.0 is not below max 2.0"),
    ('[[class]]\nmax_height_mm = { max = 2 }', "class #1 needs a name"),
    ('[[class]]\nname = "a"\n[segmentation]\nthreshold = 1', "no setting 'threshold'"),
    ('[[class]\nname = "a"', "not valid TOML"),
    ('[[class]]\nname = "unknown"', "reserved"),
])
def test_recipe_errors_name_what_is_wrong(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(RecipeError, match=message):
        Recipe.load(path)


def test_onnx_model_path_is_relative_to_the_recipe(tmp_path):
    path = tmp_path / "sub" / "r.toml"
    path.parent.mkdir()
    path.write_text('classifier = "models/m.onnx"\n[[class]]\nname = "a"\nmax_height_mm = { max = 50 }\n')
    assert Recipe.load(path).model_path() == (tmp_path / "sub" / "models" / "m.onnx").resolve()


def _box_map():
    """An analytic height map: a 10 x 6 mm box 5 mm high with a 0.5 mm-pitch grid, and a sliver of noise."""
    pitch = 0.1
    xs = np.arange(-10, 10, pitch) + pitch / 2
    ys = np.arange(0, 20, pitch) + pitch / 2
    z = np.zeros((len(ys), len(xs)), np.float32)
    inside = (np.abs(xs[None, :]) < 5) & (np.abs(ys[:, None] - 10) < 3)
    z[inside] = 5.0
    z[:5, :5] = np.nan  # unseen corner (shadow) off the part
    z[150, 20] = 2.0  # a single speckle: below min area
    return HeightMap(z, float(xs[0]), float(ys[0]), (pitch, pitch))


def test_measure_analytic_box():
    hm = _box_map()
    [region] = segment(hm, Recipe.default().segmentation)
    m = measure(hm, region)
    assert m["max_height_mm"] == pytest.approx(5.0, abs=1e-6)
    assert m["volume_mm3"] == pytest.approx(300.0, rel=1e-6)
    assert m["footprint_mm2"] == pytest.approx(60.0, rel=1e-6)
    assert m["top_range_mm"] == pytest.approx(0.0, abs=1e-6) and m["slope_deg"] == pytest.approx(0.0, abs=1e-6)
    assert m["centroid_mm"] == pytest.approx([0.0, 10.0], abs=1e-6)
    [part] = inspect_heightmap(hm, Recipe.default(), RulesClassifier(Recipe.default()))
    # flat, but the default recipe's limits want at least 100 mm^2 of footprint: it fails
    assert part.record["class"] == "flat" and part.record["decision"] == "fail"
    assert np.nanmax(part.patch) == 5.0 and part.patch.shape[0] > 60  # padded patch round the part


def test_shadow_hole_inside_a_part_is_filled():
    hm = _box_map()
    hm.z[95:105, 90:110] = np.nan  # unseen cells in the middle of the top
    [region] = segment(hm, Recipe.default().segmentation)
    m = measure(hm, region)
    assert m["footprint_mm2"] == pytest.approx(60.0, rel=1e-6) and m["volume_mm3"] == pytest.approx(300.0, rel=1e-6)


def test_mesh_is_closed_and_encloses_the_volume():
    hm = _box_map()
    [region] = segment(hm, Recipe.default().segmentation)
    patch = region.patch(hm)
    vertices, faces = heightfield_mesh(patch, region.mask, (hm.xs[region.cols.start], hm.ys[region.rows.start]), hm.pitch)
    edges = np.sort(np.vstack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # every edge shared by exactly two triangles: watertight
    # corner heights average the rim cells: the volume is within a rim cell's worth of 300 mm^3
    assert mesh_volume(vertices[faces]) == pytest.approx(300.0, rel=0.03)


def test_ply_round_trip(tmp_path):
    pts = np.random.default_rng(0).normal(size=(100, 3)).astype(np.float32)
    write_ply(tmp_path / "c.ply", pts)
    cloud = read_ply(tmp_path / "c.ply")
    assert cloud.dtype.names == ("x", "y", "z")  # no colour or stripe columns when none are given
    assert np.array_equal(np.column_stack([cloud["x"], cloud["y"], cloud["z"]]), pts)
    assert (tmp_path / "c.ply").read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
