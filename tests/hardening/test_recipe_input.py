"""Recipe files: NaN and infinite settings (TOML has both), bounds that never hold, and odd types are refused."""

import pytest

from stripeline.edge.errors import RecipeError
from stripeline.edge.parts.recipe import Recipe

BASE = '[[class]]\nname = "a"\nmax_height_mm = { max = 50 }\n'


@pytest.mark.parametrize("text, words", [
    ("[segmentation]\nthreshold_mm = nan\n" + BASE, "threshold_mm must be a number"),
    ("[segmentation]\nthreshold_mm = inf\n" + BASE, "threshold_mm must be a number"),
    ("[segmentation]\nmin_area_mm2 = 1e400\n" + BASE, "min_area_mm2 must be a number"),
    ('[[class]]\nname = "a"\nmax_height_mm = { min = nan }\n', "min must be a number"),
    ('[[class]]\nname = "a"\nmax_height_mm = { max = nan }\n', "max must be a number"),
    ("[limits]\nvolume_mm3 = { max = nan }\n" + BASE, "max must be a number"),
    ('classifier = "model.exe"\n' + BASE, "classifier must be"),
    ("name = 5\n" + BASE, "'name' must be text"),
    ("[limits]\nvolume_mm3 = { max = 1" + "0" * 400 + " }\n" + BASE, "max must be a number"),
    ("[limits]\nvolume_mm3 = { max = " + "1" * 5000 + " }\n" + BASE, "not a readable recipe file"),
])
def test_refused_with_the_setting_named(tmp_path, text, words):
    path = tmp_path / "recipe.toml"
    path.write_text(text)
    with pytest.raises(RecipeError, match=words) as exc:
        Recipe.load(path)
    assert str(path) in str(exc.value)


def test_open_bounds_and_the_shipped_recipe_still_load(tmp_path):
    path = tmp_path / "recipe.toml"
    path.write_text('[[class]]\nname = "a"\nmax_height_mm = { min = -inf, max = inf }\n')
    assert Recipe.load(path).classes[0].bounds["max_height_mm"].holds(3.0)
    assert Recipe.default().classes
