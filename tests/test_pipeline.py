import numpy as np
import pytest

from service.errors import FieldError
from service.model import PartModel
from service.pipeline import MIN_PIXELS, Perceiver
from service.results import PerceptionResponse
from tests.conftest import SAMPLE_NAMES, load_sample_frame
from tests.fixture_model import build_tiny_model


@pytest.fixture(scope="module")
def perceiver(tiny_model_path):
    return Perceiver(PartModel(tiny_model_path))


@pytest.mark.parametrize("name", SAMPLE_NAMES)
def test_sample_frames_get_an_answer_for_every_segment(perceiver, name):
    frame, truth = load_sample_frame(name)
    result = perceiver.perceive(frame)
    assert isinstance(result, PerceptionResponse)
    (obj,) = result.objects
    assert sorted(p.segment_id for p in obj.parts) == sorted(int(k) for k in truth["parts"])
    assert obj.object_class is not None and np.isclose(sum(obj.object_class.votes.values()), 1)
    assert 0 <= obj.rotation.degrees < 360 and obj.rotation.bin_width_degrees == 10
    for part in obj.parts:
        assert part.status == "classified" and part.label in perceiver.meta.full_parts
        assert part.reduced_label == part.label.split(".")[1] or part.reduced_label in perceiver.meta.reduced_parts
        assert [t.probability for t in part.top_k] == sorted((t.probability for t in part.top_k), reverse=True)
        assert part.pixels == int((frame.segments == part.segment_id).sum())
    assert {"preprocess", "model", "postprocess"} <= set(result.timings_ms)


def test_one_batched_call_gives_same_answers_as_single_parts(perceiver):
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    inputs = perceiver.inputs(perceiver.preprocess(frame))
    together = perceiver.model.predict(inputs)["full_part"]
    alone = np.concatenate([perceiver.model.predict(inputs[i : i + 1])["full_part"] for i in range(len(inputs))])
    assert np.allclose(together, alone, atol=1e-5)


def test_objects_grouping_and_unassigned(perceiver):
    frame, truth = load_sample_frame(SAMPLE_NAMES[0])
    ids = sorted(int(k) for k in truth["parts"])
    result = perceiver.perceive(frame, objects=[[ids[0]], ids[1:2]], top_k=2)
    assert [o.segment_ids for o in result.objects] == [[ids[0]], [ids[1]]]
    assert result.unassigned_segment_ids == ids[2:]
    assert all(len(p.top_k) == 2 for o in result.objects for p in o.parts)


def test_slivers_and_depthless_segments_are_reported_not_classified(perceiver):
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    ys, xs = np.nonzero(frame.segments)
    frame.segments[ys[0], xs[0]] = 99  # a one-pixel sliver
    big = int(np.bincount(frame.segments.ravel())[1:].argmax()) + 1
    frame.depth[frame.segments == big] = 0
    obj = perceiver.perceive(frame).objects[0]
    by_id = {p.segment_id: p for p in obj.parts}
    assert by_id[99].status == "too_small" and by_id[99].label is None and str(MIN_PIXELS) in by_id[99].reason
    assert by_id[big].status == "no_depth" and by_id[big].weight == 0
    assert obj.object_class is not None


def test_mask_only_model_classifies_depthless_segments(tmp_path):
    perceiver = Perceiver(PartModel(build_tiny_model(tmp_path / "m.onnx", channels=("mask",), heads=("full_part",))))
    frame, _ = load_sample_frame(SAMPLE_NAMES[1])
    frame.depth[:] = 0
    obj = perceiver.perceive(frame).objects[0]
    assert all(p.status == "classified" and p.reduced_label is None for p in obj.parts)
    assert obj.rotation is None


@pytest.mark.parametrize(
    ("mutate", "objects", "field"),
    [
        (lambda f: f.segments.fill(0), None, "segments"),
        (lambda f: setattr(f, "segments", f.segments[:-1]), None, "segments"),
        (lambda f: setattr(f, "intensity", f.intensity[:, :-2]), None, "rgb"),
        (lambda f: None, [[1, 4242]], "options.objects"),
        (lambda f: None, [[]], "options.objects"),
        (lambda f: None, [[1], [1]], "options.objects"),
        (lambda f: setattr(f, "depth_scale", 0.0), None, "options.depth_scale"),
    ],
)
def test_bad_frames_name_the_field(perceiver, mutate, objects, field):
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    mutate(frame)
    with pytest.raises(FieldError) as info:
        perceiver.perceive(frame, objects=objects)
    assert info.value.field == field
