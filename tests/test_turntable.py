import pytest

from models.turntable import (GROUPINGS, OBJECTS, DatasetError, Task, TurntableDataset, label_of, read_gray, real_pose,
                              scan_sequences)


def test_reader_discovers_sequences_and_azimuth(fake_turntable):
    dataset = TurntableDataset.open(fake_turntable)
    assert dataset.class_names == ("can", "valve", "wrench")
    frames = dataset.sequences["can/object-sideways"]
    assert len(frames) == 48
    assert frames[0].azimuth_deg == 0.0
    assert frames[12].azimuth_deg == pytest.approx(90.0)


def test_gap_in_frame_numbers_names_the_sequence(fake_turntable):
    (fake_turntable / "can" / "object-sideways-frame-007.png").unlink()
    with pytest.raises(DatasetError, match=r"can.*gap in frame numbers.*007"):
        scan_sequences(fake_turntable)


def test_missing_folder_is_named(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        scan_sequences(tmp_path / "nowhere")


def test_bad_file_name_is_named(fake_turntable):
    (fake_turntable / "can" / "oops.png").write_bytes(b"")
    with pytest.raises(DatasetError, match="oops.png"):
        scan_sequences(fake_turntable)


def test_empty_and_corrupt_png(fake_turntable):
    empty = fake_turntable / "can" / "object-sideways-frame-003.png"
    empty.write_bytes(b"")
    with pytest.raises(DatasetError, match=r"frame-003.png: image file is empty"):
        read_gray(empty)
    corrupt = fake_turntable / "can" / "object-sideways-frame-004.png"
    corrupt.write_bytes(b"\x89PNG not really")
    with pytest.raises(DatasetError, match=r"frame-004.png: not a readable image"):
        read_gray(corrupt)


def test_groupings_cover_every_object():
    for grouping in GROUPINGS:
        labels = {label_of(name, grouping) for name in OBJECTS}
        expected = {"objects17": 18, "objects18": 18, "classes12": 12, "materials6": 6}[grouping]
        assert len(labels) == expected
    assert not Task("objects17").includes("rotating-platform")
    assert Task("objects18").includes("rotating-platform")


def test_manifest_hash_changes_with_content(fake_turntable):
    before = TurntableDataset.open(fake_turntable).manifest_hash()
    path = fake_turntable / "can" / "object-sideways-frame-000.png"
    data = bytearray(path.read_bytes())
    data[-20] ^= 1
    path.write_bytes(bytes(data))
    assert TurntableDataset.open(fake_turntable).manifest_hash() != before


def test_every_problem_is_reported_in_one_bounded_message(fake_turntable):
    (fake_turntable / "can" / "oops.png").write_bytes(b"")
    (fake_turntable / "can" / "object-standingzzz-frame-000.png").write_bytes(b"")
    (fake_turntable / "can" / "object-sideways-frame-0005.png").write_bytes(b"")  # frame 5 twice
    (fake_turntable / "mystery-object").mkdir()
    for i in range(12):
        (fake_turntable / "wrench" / f"bad-{i}.png").write_bytes(b"")
    with pytest.raises(DatasetError) as caught:
        scan_sequences(fake_turntable)
    message = str(caught.value)
    assert "16 problem(s)" in message and "... and 6 more" in message
    assert "mystery-object/: not an object of the dataset" in message
    assert "can/oops.png" in message and "unknown pose 'standingzzz'" in message
    assert "object-sideways-frame-005.png: frame 5 also in object-sideways-frame-0005.png" in message
    assert len(message) < 2000


def test_a_synthetic_set_may_hold_other_objects(fake_turntable):
    (fake_turntable / "can").rename(fake_turntable / "toy-submarine")
    with pytest.raises(DatasetError, match="toy-submarine"):
        scan_sequences(fake_turntable)
    (fake_turntable / "manifest.json").write_text("{}")
    assert "toy-submarine/object-sideways" in scan_sequences(fake_turntable)


@pytest.mark.parametrize("width, height", [(10000, 10), (60000, 60000), (4, 4)])
def test_images_no_sonar_crop_can_be_are_refused_before_decoding(tmp_path, width, height):
    import struct
    import zlib

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    header = b"\x89PNG\r\n\x1a\n" + struct.pack(">I", len(ihdr)) + chunk + struct.pack(">I", zlib.crc32(chunk))
    path = tmp_path / "object-sideways-frame-000.png"
    path.write_bytes(header + b"\x00" * 64)  # a bomb's data would follow; it is never decoded
    with pytest.raises(DatasetError, match=rf"{width} x {height} px cannot be a sonar crop"):
        read_gray(path)


def test_a_synthetic_draws_pose_is_its_real_pose():
    assert [real_pose(p) for p in ("sideways", "standing", "sidewaysab", "standingzz")] == [
        "sideways", "standing", "sideways", "standing"]
    with pytest.raises(ValueError, match="unknown pose 'upright'"):
        real_pose("upright")
