from service import labels


def test_counts_and_names():
    assert len(labels.CLASSES) == 8
    assert len(labels.FULL_PARTS) == 28
    assert len(labels.REDUCED_PARTS) == 16
    assert labels.FULL_PARTS[0] == "chair.leg"
    assert "four_legged.ears" in labels.FULL_PARTS


def test_mappings_are_consistent():
    for i, full in enumerate(labels.FULL_PARTS):
        cls, part = full.split(".")
        assert labels.CLASSES[labels.FULL_TO_CLASS[i]] == cls
        assert labels.REDUCED_PARTS[labels.FULL_TO_REDUCED[i]] == part
    # Same-named parts of different classes merge: "stand" appears in four classes.
    stands = [p for p in labels.FULL_PARTS if p.endswith(".stand")]
    assert {labels.FULL_TO_REDUCED[labels.FULL_PART_INDEX[p]] for p in stands} == {labels.REDUCED_PART_INDEX["stand"]}
    assert len(stands) == 4
