from importlib import resources

import numpy as np
import pytest

from dexfruit.sim.catalogue import FRUIT_KINDS, load_catalogue, sample_instance

CAT = load_catalogue()
# The paper's size classes by measured length (cm): (lower, upper) bounds per class.
PAPER_CLASSES = {
    "strawberry": {"small": (0, 4), "medium": (4, 6), "large": (6, 99)},
    "tomato": {"small": (0, 3), "medium": (3, 99)},
    "blackberry": {"small": (0, 2.5), "medium": (2.5, 3.5), "large": (3.5, 99)},
}


@pytest.mark.parametrize("kind", FRUIT_KINDS)
def test_size_classes_follow_the_paper(kind):
    spec = CAT.fruit(kind)
    assert set(spec.sizes) == set(PAPER_CLASSES[kind])
    for size, (lo, hi) in PAPER_CLASSES[kind].items():
        length = np.array(spec.sizes[size].length) * 100
        assert lo <= length[0] <= length[1] < hi
        rng = np.random.default_rng(1)
        for _ in range(20):
            inst = sample_instance(spec, size, rng)
            assert lo <= inst.length * 100 < hi
            assert spec.sizes[size].mass[0] <= inst.mass <= spec.sizes[size].mass[1]


def test_only_tomatoes_hide_their_bruises():
    assert CAT.fruit("tomato").bruise_visibility == 0.0
    assert CAT.fruit("strawberry").bruise_visibility > 0.0
    assert CAT.fruit("blackberry").bruise_visibility > 0.0


def test_bad_names_give_clear_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown fruit"):
        CAT.fruit("banana")
    with pytest.raises(ValueError, match="no size 'large'"):
        CAT.fruit("tomato").size_class("large")
    broken = tmp_path / "fruits.toml"
    text = resources.files("dexfruit.sim").joinpath("assets/fruits.toml").read_text()
    broken.write_text(text.replace("friction = 0.6", "frictoin = 0.6", 1))
    with pytest.raises(ValueError, match="missing \\['friction'\\], unknown \\['frictoin'\\]"):
        load_catalogue(broken)
