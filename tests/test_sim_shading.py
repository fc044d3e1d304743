"""The rig's renderer shades what the mirrors show as the camera would see it: a reflection
reverses handedness, and a reflected surface must keep its lit face (a mirrored ruler bar once
rendered as if lit from behind, its dots dim enough for JPEG to move them 0.2-0.8 px)."""
from dataclasses import replace

import numpy as np
import pytest

from facecap_sim.capture import Simulator
from facecap_sim.config import PRESETS, RIG_PRESETS
from facecap_sim.render import render
from facecap_sim.scene import AMBIENT, DIFFUSE, LIGHT_DIR, MIRROR_REFLECTANCE

RULER_CENTRE = "ruler_centre"
#: pixels this near the centre dot (px) include some of the bar around it
NEAR_PX = 8.0
#: a pixel fully on the bar has its shaded colour to float precision
COLOUR_TOLERANCE = 1e-3


@pytest.mark.parametrize("rig_name", sorted(RIG_PRESETS))
def test_a_mirrored_rectangle_keeps_its_normal(rig_name):
    sim = Simulator(replace(PRESETS["sample"], frames=1, rig=RIG_PRESETS[rig_name]))
    plate = sim.scene(0).ruler_plate
    for mirror in sim.rig.mirrors:
        np.testing.assert_allclose(plate.reflected(mirror).normal, mirror.H @ plate.normal,
                                   atol=1e-12)


@pytest.mark.parametrize("rig_name", sorted(RIG_PRESETS))
def test_the_ruler_bar_is_lit_alike_in_the_mirrors_and_in_front(rig_name):
    """A Lambertian bar looks the same from any side, and a mirror only dims it by its
    reflectance: near the ruler's centre dot, every view shows the lit bar's colour."""
    sim = Simulator(replace(PRESETS["sample"], frames=1, rig=RIG_PRESETS[rig_name]))
    scene, truth = sim.scene(0), sim.truth(0)
    image = render(scene, sim.rig)                                  # float BGR, no artefacts
    plate = scene.ruler_plate
    lit = np.array(plate.colour) * (AMBIENT + DIFFUSE * max(plate.normal @ LIGHT_DIR, 0.0))
    i = sim.rig.marker_names.index(RULER_CENTRE)
    yy, xx = np.mgrid[:image.shape[0], :image.shape[1]]
    for view, gain in ((0, 1.0), (1, MIRROR_REFLECTANCE), (2, MIRROR_REFLECTANCE)):
        assert truth.visible[view, i], view
        x, y = truth.uv[view, i]
        near = image[np.hypot(xx - x, yy - y) <= NEAR_PX]
        matching = np.abs(near - gain * lit).max(axis=1) < COLOUR_TOLERANCE
        assert matching.sum() >= 3, (view, matching.sum(), gain * lit)
