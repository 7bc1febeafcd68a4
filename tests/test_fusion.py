import numpy as np

from service.fusion import (
    angular_error,
    answered_parts,
    answered_reduced,
    circular_mean_degrees,
    fuse_rotation,
    fuse_rotation_bins,
    part_weights,
    vote_object_class,
)
from service.labels import CLASS_INDEX, CLOSED, FULL_PART_INDEX, FULL_PARTS, OPEN, REDUCED_PARTS


def _one_hot(full: str, p: float = 1.0) -> np.ndarray:
    probs = np.full(28, (1 - p) / 27)
    probs[FULL_PART_INDEX[full]] = p
    return probs


def test_vote_sums_parts_of_each_class():
    probs = np.stack([_one_hot("chair.leg"), _one_hot("chair.seat"), _one_hot("lamp.stand")])
    votes = vote_object_class(probs, np.ones(3))
    assert np.isclose(votes.sum(), 1)
    assert np.argmax(votes) == CLASS_INDEX["chair"]
    assert np.isclose(votes[CLASS_INDEX["chair"]], 2 / 3)


def test_slivers_do_not_sway_the_vote():
    # Two real chair parts (2000 px each) against ten confident lamp slivers of 5 px.
    probs = np.stack([_one_hot("chair.back", 0.8), _one_hot("chair.seat", 0.8)] + [_one_hot("lamp.lamp")] * 10)
    pixels = np.array([2000, 2000] + [5] * 10)
    votes = vote_object_class(probs, part_weights(pixels, probs))
    assert np.argmax(votes) == CLASS_INDEX["chair"]
    assert votes[CLASS_INDEX["chair"]] > 0.6


def test_unsure_parts_weigh_less():
    probs = np.stack([_one_hot("guitar.neck", 0.95), _one_hot("vase.head", 0.2)])
    w = part_weights(np.array([400, 400]), probs)
    assert w[0] > 4 * w[1]


def test_rotation_fusion_interpolates_inside_winning_bin():
    bins = np.zeros((2, 36))
    bins[0, 10] = 0.7
    bins[0, 11] = 0.3
    bins[1, 10] = 1.0
    degrees, best, prob = fuse_rotation_bins(bins, np.ones(2))
    assert best == 10
    assert 105 < degrees < 110  # pulled from the bin centre 105 towards bin 11
    assert np.isclose(prob, 0.85)


def test_rotation_fusion_wraps_around_zero():
    bins = np.zeros((1, 36))
    bins[0, 0] = 0.5
    bins[0, 35] = 0.5
    degrees, best, _ = fuse_rotation_bins(bins, np.ones(1))
    assert degrees < 5 or degrees > 355


def test_angular_error_is_symmetric_and_wraps():
    assert angular_error(350, 10) == 20
    assert angular_error(10, 350) == 20
    assert angular_error(0, 180) == 180
    assert angular_error(720, 0) == 0
    assert np.isclose(circular_mean_degrees(np.array([350.0, 10.0]), np.ones(2)), 0) or np.isclose(
        circular_mean_degrees(np.array([350.0, 10.0]), np.ones(2)), 360
    )


def test_fuse_rotation_decodes_both_modes():
    bins = np.zeros((2, 36))
    bins[:, 4] = 1.0
    degrees, best, prob = fuse_rotation(bins, np.ones(2), "binned")
    assert (degrees, best, prob) == fuse_rotation_bins(bins, np.ones(2)) and best == 4
    degrees, best, prob = fuse_rotation(np.array([[350.0], [20.0]]), np.array([1.0, 2.0]), "regression")
    assert best is None and prob is None
    assert np.isclose(degrees, circular_mean_degrees(np.array([350.0, 20.0]), np.array([1.0, 2.0])))
    assert 0 < degrees < 20


def test_parts_are_answered_within_the_objects_class():
    # A chair whose seat the head ranks as a four-legged body first: within the chair its best is the seat.
    seat = _one_hot("chair.seat", 0.3)
    seat[FULL_PART_INDEX["four_legged.body"]] = 0.4
    probs = np.stack([_one_hot("chair.leg", 0.9), seat, _one_hot("chair.back", 0.8)])
    chair = CLASS_INDEX["chair"]
    assert np.argmax(vote_object_class(probs, part_weights(np.array([900, 900, 900]), probs))) == chair
    answered = answered_parts(probs, CLOSED.full_to_class, chair)
    assert [FULL_PARTS[i] for i in answered] == ["chair.leg", "chair.seat", "chair.back"]
    reduced = np.full((3, 16), 0.01)
    reduced[0, REDUCED_PARTS.index("leg")] = 0.5
    reduced[1, REDUCED_PARTS.index("body")] = 0.6  # not a chair's
    reduced[1, REDUCED_PARTS.index("seat")] = 0.3
    reduced[2, REDUCED_PARTS.index("back")] = 0.7
    got = answered_reduced(reduced, CLOSED.full_to_class, CLOSED.full_to_reduced, chair)
    assert [REDUCED_PARTS[i] for i in got] == ["leg", "seat", "back"]


def test_the_parts_of_an_object_answered_unknown_keep_their_own_best_part():
    probs = np.zeros((2, len(OPEN.full_parts)))
    probs[:, FULL_PART_INDEX["goblet.stand"]] = 0.6
    probs[:, -1] = 0.4
    unknown = OPEN.classes.index("unknown")
    kept = answered_parts(probs, OPEN.full_to_class, unknown, unknown_class=unknown)
    assert [OPEN.full_parts[i] for i in kept] == ["goblet.stand"] * 2
    within = answered_parts(probs, OPEN.full_to_class, unknown)  # without the rule: the class's only part
    assert [OPEN.full_parts[i] for i in within] == ["unknown"] * 2
