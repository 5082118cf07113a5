

def test_bag_stamp_moved_in_place_is_refused(tmp_path):
    """A header stamp moved by 1 ns, order kept: found by the fuzz suite loading silently (an MCAP
    bag); the stamps' checksum catches it."""
    import struct

    pytest.importorskip("rosbags")
    from intent.session_rosbag import read_bag, write_bag
    from intent.sessions import SessionError
    from test_fuzz_files import small_session

    path = write_bag(small_session(), tmp_path / "s.bag", version=1)
    raw = path.read_bytes()
    stamp = struct.pack("<II", 10, 100_000_000)  # 10.1 s: the second gaze sample and the reach event
    assert raw.count(stamp) >= 2
    (tmp_path / "moved.bag").write_bytes(raw.replace(stamp, struct.pack("<II", 10, 100_000_001)))
    with pytest.raises(SessionError, match=r"moved\.bag: topic '/(gaze|events)'.*stamp"):
        read_bag(tmp_path / "moved.bag")
