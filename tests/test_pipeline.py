import asyncio
import io
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest

from service.camera import Intrinsics
from service.errors import FieldError
from service.model import PartModel
from service.options import PerceiveOptions
from service.pipeline import MIN_PIXELS, EncodedFrame, Frame, Perceiver, Prediction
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
        assert part.label.split(".")[0] == obj.object_class.label  # answered within the object's class
        assert part.reduced_label == part.label.split(".")[1] or part.reduced_label in perceiver.meta.reduced_parts
        assert [t.probability for t in part.top_k] == sorted((t.probability for t in part.top_k), reverse=True)
        assert part.pixels == int((frame.segments == part.segment_id).sum())
    assert {"preprocess", "model", "postprocess"} <= set(result.timings_ms)


def _npy(image: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, image, allow_pickle=False)
    return buffer.getvalue()


@pytest.mark.parametrize("encoding", ["npy", "png", "png-mask-free"])
def test_async_driver_offloads_each_stretch_once(perceiver, encoding):
    """perceive_async hands the CPU steps up to each model call to one offloaded call (not one per step), and
    the PNG work side by side (a call each: the decodes, the segmentation beside the colour decode, the
    segmentation's encode beside the first crops); its answer and its stages' timings are perceive's."""
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    images = (frame.intensity, frame.depth, frame.segments.astype(np.uint16))
    encode = _npy if encoding == "npy" else (lambda image: cv2.imencode(".png", image)[1].tobytes())
    intrinsics = {k: getattr(frame.intrinsics, k) for k in ("fx", "fy", "cx", "cy")}
    options = PerceiveOptions(**intrinsics, depth_scale=frame.depth_scale)
    rgb, depth, segments = (encode(image) for image in images)
    encoded = EncodedFrame(rgb, depth, None if encoding == "png-mask-free" else segments, options=options)
    offloaded: list[str] = []

    async def offload(fn, *args):
        offloaded.append(fn.__name__)
        return fn(*args)

    async def predict(inputs):
        return Prediction(perceiver.model.predict(inputs), model_ms=0.0)

    answer = asyncio.run(perceiver.perceive_async(encoded, predict, offload))
    expected_calls = {
        "npy": ["_advance", "_advance"],  # the loads, preprocessing and crops; after the model call, the rest
        "png": ["_advance", "decode_intensity", "decode_depth", "decode_segments", "_advance", "_advance"],
        "png-mask-free": [
            *("_advance", "_decoded_at", "_decode_segment"),  # the depth decoded and segmented beside the colour
            *("_advance", "next", "from_array"),  # planning; the first crops beside the segmentation's encode
            *("_advance", "_advance"),
        ],
    }
    assert offloaded == expected_calls[encoding]
    expected = perceiver.perceive(encoded)
    assert [o.model_dump() for o in answer.objects] == [o.model_dump() for o in expected.objects]
    assert set(answer.timings_ms) == set(expected.timings_ms)
    assert ("segment" in answer.timings_ms) == (encoding == "png-mask-free")


class _CountingExecutor(ThreadPoolExecutor):
    """A thread pool of one that names every function it is given."""

    def __init__(self):
        super().__init__(1)
        self.ran: list[str] = []

    def submit(self, fn, /, *args, **kwargs):
        self.ran.append(fn.__name__)
        return super().submit(fn, *args, **kwargs)


@pytest.mark.parametrize("encoding", ["png", "png-mask-free"])
def test_perceive_beside_an_executor_gives_the_same_answer(perceiver, encoding):
    """perceive(beside=...) runs the PNG work after the first of each side-by-side stretch in the executor (the
    depth and mask decodes; for a frame without a mask the depth's decode and segmentation, then the
    segmentation's encode), and answers exactly as without it; a bad image raises its field error either way."""
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    png = [cv2.imencode(".png", image)[1].tobytes() for image in (frame.intensity, frame.depth, frame.segments)]
    intrinsics = {k: getattr(frame.intrinsics, k) for k in ("fx", "fy", "cx", "cy")}
    options = PerceiveOptions(**intrinsics, depth_scale=frame.depth_scale)
    encoded = EncodedFrame(png[0], png[1], None if encoding == "png-mask-free" else png[2], options=options)
    with _CountingExecutor() as beside:
        answer = perceiver.perceive(encoded, beside=beside)
        expected = {"png": ["decode_depth", "decode_segments"], "png-mask-free": ["_decode_segment", "from_array"]}
        assert beside.ran == expected[encoding]
        alone = perceiver.perceive(encoded)
        assert [o.model_dump() for o in answer.objects] == [o.model_dump() for o in alone.objects]
        assert answer.segmentation == alone.segmentation and set(answer.timings_ms) == set(alone.timings_ms)
        broken = EncodedFrame(png[0], b"not a png", encoded.segments, options=options)
        with pytest.raises(FieldError) as error:
            perceiver.perceive(broken, beside=beside)
        assert error.value.field == "depth"


def test_centroid_of_a_large_object_is_the_median_of_its_points(perceiver):
    """A 64,000-pixel object's centroid (the median of a strided sample of its points) lies within a millimetre of
    the median of all its points; readings on a few of its pixels only still give one."""
    h, w = 400, 400
    rows, cols = np.mgrid[0:h, 0:w]
    depth = (1500 + rows + 2 * cols % 97).astype(np.uint16)  # millimetres
    segments = np.zeros((h, w), np.int32)
    segments[40:360, 100:300] = 1
    frame = Frame(np.full((h, w), 128, np.uint8), depth, segments, Intrinsics(cx=199.5, cy=199.5), 1000.0)
    (obj,) = perceiver.preprocess(frame).objects
    v, u = np.nonzero(segments)
    z = depth[v, u] / 1000.0
    exact = [np.median((u - 199.5) * z / 525.0), np.median((v - 199.5) * z / 525.0), np.median(z)]
    assert np.allclose(obj.centroid_m, exact, atol=1e-3)
    sparse = np.where((rows % 7 == 3) & (cols % 5 == 1), depth, 0).astype(np.uint16)
    (obj,) = perceiver.preprocess(Frame(frame.intensity, sparse, segments, frame.intrinsics, 1000.0)).objects
    assert obj.centroid_m is not None and abs(obj.centroid_m[2] - exact[2]) < 0.01


def test_one_batched_call_gives_same_answers_as_single_parts(perceiver):
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    inputs = perceiver.inputs(perceiver.preprocess(frame))
    together = perceiver.model.predict(inputs)["full_part"]
    alone = np.concatenate([perceiver.model.predict(inputs[i : i + 1])["full_part"] for i in range(len(inputs))])
    assert np.allclose(together, alone, atol=1e-5)


def test_parts_are_answered_within_their_objects_class(perceiver):
    frame, _ = load_sample_frame(SAMPLE_NAMES[0])
    prepared = perceiver.preprocess(frame)
    meta = perceiver.meta
    outputs = perceiver.model.predict(perceiver.inputs(prepared))
    full = np.full_like(outputs["full_part"], 0.001)
    full[:, meta.full_parts.index("chair.leg")] = 0.9  # every part a chair leg ...
    full[0] = 0.001  # ... but the first, which its head ranks a lamp's stand first
    full[0, meta.full_parts.index("lamp.stand")] = 0.95
    full[0, meta.full_parts.index("chair.seat")] = 0.3
    reduced = np.full_like(outputs["reduced_part"], 0.001)
    reduced[:, meta.reduced_parts.index("leg")] = 0.5
    reduced[0, meta.reduced_parts.index("stand")] = 0.8
    result = perceiver.postprocess(prepared, outputs | {"full_part": full, "reduced_part": reduced})
    (obj,) = result.objects
    assert obj.object_class.label == "chair"
    first = next(p for p in obj.parts if p.status == "classified")
    assert first.top_k[0].label == "lamp.stand"  # the head's own ranking stays
    assert (first.label, first.reduced_label) == ("chair.seat", "leg")
    assert np.isclose(first.probability, 0.3, atol=1e-6) and np.isclose(first.reduced_probability, 0.5, atol=1e-6)
    assert all(p.label.startswith("chair.") for p in obj.parts if p.status == "classified")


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


def test_pixels_by_object_are_each_objects_pixels_in_ascending_order():
    """One sort by object gives each object exactly its pixels, ascending, as a scan per object did; pixels of
    segments in no object are left out."""
    from service.pipeline import _pixels_by_object

    rng = np.random.default_rng(3)
    segments = rng.integers(0, 40, size=(60, 80))
    where = np.flatnonzero(segments.ravel() != 0)
    ids_at = segments.ravel()[where]
    present = list(np.unique(ids_at))
    shuffled = [int(i) for i in rng.permutation(present)]
    groups = [shuffled[k : k + 5] for k in range(0, 30, 5)]  # 6 objects; the other segments in none
    for group, at in zip(groups, _pixels_by_object(where, ids_at, groups, int(segments.max()) + 1), strict=True):
        expected = where[np.isin(ids_at, group)]
        assert np.array_equal(at, expected)
    assert _pixels_by_object(where[:0], ids_at[:0], [], 1) == []
