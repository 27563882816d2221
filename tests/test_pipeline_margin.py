"""The Pipeline's selection defaults (issue 24, item 4): the margin on by default, in centimetres
where a camera converts them; with a camera the direction field and Gaussian window too; the
paper's rule with direction="paper", margin=0; and the user's own choices kept."""

from __future__ import annotations

import numpy as np
import pytest

import graspsel
from graspsel.examples import collar_example
from graspsel.pipeline import DEFAULT_FIELD, DEFAULT_MARGIN_CM, DEFAULT_MARGIN_PX, Pipeline


class FixedMask:
    num_classes = 4

    def __init__(self, mask: np.ndarray) -> None:
        self.mask = mask

    def predict(self, rgb, depth, **_):
        return self.mask


def pixels(result) -> list:
    return [(g.side, g.pixel) for g in result.grasps]


def frame():
    s = collar_example()
    rgb = np.zeros((*s.mask.shape, 3), np.uint8)
    return s, rgb


def test_the_default_with_a_camera_is_the_field_with_the_margin_in_centimetres():
    s, rgb = frame()
    pipe = Pipeline(FixedMask(s.mask), camera=s.camera)
    assert pipe.select_options == {**DEFAULT_FIELD, "margin_cm": DEFAULT_MARGIN_CM}
    got = pipe.grasps(rgb, s.depth)
    want = graspsel.select_report(s.mask, s.depth, camera=s.camera, **DEFAULT_FIELD,
                                  margin_cm=DEFAULT_MARGIN_CM)
    assert pixels(got) == pixels(want) and len(want.grasps) == 2
    assert got.selection.px_per_cm is not None
    assert got.selection.margin == pytest.approx(DEFAULT_MARGIN_CM * got.selection.px_per_cm)
    assert got.selection.margin > 1  # it does something at this scale (0.8 m, 480x640)
    # and the field is not the paper's rule here: the default can be told from it
    paper = graspsel.select_report(s.mask, s.depth, camera=s.camera, margin_cm=DEFAULT_MARGIN_CM)
    assert pixels(paper) != pixels(want)


def test_default_margin_is_in_pixels_without_a_camera():
    s, rgb = frame()
    got = Pipeline(FixedMask(s.mask)).grasps(rgb, s.depth)
    assert got.selection.margin == DEFAULT_MARGIN_PX
    assert pixels(got) == pixels(graspsel.select_report(s.mask, s.depth, margin=DEFAULT_MARGIN_PX))


def test_direction_paper_and_margin_zero_is_the_papers_rule():
    s, rgb = frame()
    pipe = Pipeline(FixedMask(s.mask), camera=s.camera, direction="paper", margin=0)
    assert pipe.select_options == {"direction": "paper", "margin": 0}
    got = pipe.grasps(rgb, s.depth)
    assert pixels(got) == pixels(graspsel.select_report(s.mask, s.depth, camera=s.camera))
    assert got.selection.margin == 0


def test_a_neighbourhood_option_of_the_users_keeps_the_field_out():
    """Any one neighbourhood option given: the rest are select's (the paper's), not the
    field's, so a user's radius is never mixed with the field's window."""
    s, _ = frame()
    for opts in ({"radius": 4}, {"flatness": "paper"}, {"window": "square"},
                 {"min_neighbours": 5}, {"radius_cm": 2.0}):
        pipe = Pipeline(FixedMask(s.mask), camera=s.camera, **opts)
        assert pipe.select_options == {**opts, "margin_cm": DEFAULT_MARGIN_CM}, opts


def test_the_margin_moves_grasps_off_a_ragged_outside_border():
    """A band whose outside border is ragged (as a model's is): the paper's rule takes a pixel
    on that border, the default margin one at least its width inside it."""
    s, rgb = frame()
    mask = s.mask.copy()
    rng = np.random.default_rng(0)
    outer = np.argwhere(mask == 1)
    # Fray the outside: a third of the outer-edge pixels touching the background lose a
    # neighbour to it, as a model's uncertain border does.
    bg = mask == 0
    touching = [(r, c) for r, c in outer if bg[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2].any()]
    for r, c in [touching[i] for i in rng.choice(len(touching), len(touching) // 3, False)]:
        mask[r, c] = 0
    paper = Pipeline(FixedMask(mask), camera=s.camera, direction="paper",
                     margin=0).grasps(rgb, s.depth)
    margin = Pipeline(FixedMask(mask), camera=s.camera, direction="paper").grasps(rgb, s.depth)
    assert len(paper.grasps) == len(margin.grasps) == 2

    def to_outside(g) -> float:
        u, v = g.pixel
        others = np.argwhere((mask != 1) & (mask != 2))
        return float(np.sqrt(((others - [v, u]) ** 2).sum(axis=1)).min())

    r = margin.selection.margin
    assert all(to_outside(g) >= r for g in margin.grasps)
    assert min(to_outside(g) for g in paper.grasps) < r


def test_a_users_margin_is_kept():
    s, rgb = frame()
    got = Pipeline(FixedMask(s.mask), camera=s.camera, margin=2).grasps(rgb, s.depth)
    assert got.selection.margin == 2
    got = Pipeline(FixedMask(s.mask), camera=s.camera, margin_cm=0.3).grasps(rgb, s.depth)
    assert got.selection.margin == pytest.approx(0.3 * got.selection.px_per_cm)


@pytest.mark.parametrize("value", ["-1", "nan", "1e300"])
def test_grasp_refuses_a_bad_margin_before_any_file_is_read(tmp_path, capsys, value):
    from graspsel.cli import main

    rc = main(["grasp", "--rgb", str(tmp_path / "none.png"), "--depth",
               str(tmp_path / "none.png"), "--camera", str(tmp_path / "none.json"),
               "--out", str(tmp_path / "g.json"), "--margin-cm", value])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1, err
    assert "--margin-cm: must be 0..100 centimetres" in err


def test_pipeline_passes_a_users_field_through_with_its_margin():
    """A field of the user's own (another radius) is kept whole, with the default margin."""
    s = collar_example()
    rgb = np.zeros((*s.mask.shape, 3), np.uint8)
    opts = {**DEFAULT_FIELD, "radius_cm": 3.0}
    pipe = Pipeline(FixedMask(s.mask), camera=s.camera, **opts)
    assert pipe.select_options == {**opts, "margin_cm": 0.6}
    got = pipe.grasps(rgb, s.depth)
    want = graspsel.select_report(s.mask, s.depth, camera=s.camera, **opts, margin_cm=0.6)
    assert pixels(got) == pixels(want) and len(want.grasps) == 2
    plain = Pipeline(FixedMask(s.mask))
    assert "direction" not in plain.select_options and "window" not in plain.select_options


def test_a_side_too_short_for_the_fields_window_falls_back_to_the_papers_offsets():
    """The default field's 4 cm window needs 2r outer pixels in a candidate's square; a collar
    side with only a short stretch of outer edge has none, and the Pipeline then selects with
    the paper's offsets and its margin, saying so; a user's own field does not fall back."""
    s, rgb = frame()
    mask = s.mask.copy()
    centre = graspsel.select_report(s.mask, s.depth, camera=s.camera).centre
    rows, cols = np.nonzero(mask == 1)
    left = cols < centre[0]
    # keep a disc of radius 3 px of the left side's outer edge, the rest becomes inner edge
    i = np.flatnonzero(left)[len(np.flatnonzero(left)) // 2]
    keep = left & ((rows - rows[i]) ** 2 + (cols - cols[i]) ** 2 <= 9)
    mask[rows[left & ~keep], cols[left & ~keep]] = 2
    field = graspsel.select_report(mask, s.depth, camera=s.camera, **DEFAULT_FIELD,
                                   margin_cm=DEFAULT_MARGIN_CM)
    paper = graspsel.select_report(mask, s.depth, camera=s.camera, margin_cm=DEFAULT_MARGIN_CM)
    assert len(field.grasps) == 1 and len(paper.grasps) == 2
    got = Pipeline(FixedMask(mask), camera=s.camera).grasps(rgb, s.depth)
    assert got.field_fell_back and got.to_dict()["field_fell_back"] is True
    assert pixels(got) == pixels(paper) and got.selection.radius == paper.radius == 3
    own = Pipeline(FixedMask(mask), camera=s.camera, **DEFAULT_FIELD).grasps(rgb, s.depth)
    assert not own.field_fell_back and pixels(own) == pixels(field)
    whole = Pipeline(FixedMask(s.mask), camera=s.camera).grasps(rgb, s.depth)
    assert not whole.field_fell_back and len(whole.grasps) == 2
