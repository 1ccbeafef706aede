"""Reading video files: grey conversion, 16-bit scaling, fps, clear errors."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from palpate.sensing.base import FrameSource
from palpate.sensing.errors import SourceError, VideoFileError
from palpate.sensing.video_file import VideoFileSource, read_video, to_grey_float


def _write(path, frames_bgr, fps=25.0):
    rows, cols = frames_bgr[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (cols, rows), isColor=True)
    for f in frames_bgr:
        writer.write(f)
    writer.release()


def test_colour_video_is_read_as_grey_with_a_note(tmp_path, caplog):
    frames = [np.full((24, 32, 3), (10 * i, 100, 200), np.uint8) for i in range(6)]
    path = tmp_path / "c.avi"
    _write(path, frames, fps=25.0)
    with caplog.at_level(logging.WARNING, logger="palpate.sensing.video_file"):
        video, fps = read_video(path)
    assert video.shape == (6, 24, 32) and video.dtype == np.float32
    assert fps == pytest.approx(25.0)
    expected = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY)[0, 0] for f in frames]
    np.testing.assert_allclose(video[:, 0, 0], expected, atol=1.5)
    assert sum("converted to grey" in r.message for r in caplog.records) == 1


def test_grey_stored_in_three_equal_channels_is_taken_as_is_without_a_note(rng):
    grey = rng.integers(0, 256, (24, 32), dtype=np.uint8)
    image, notes = to_grey_float(np.dstack([grey, grey, grey]))
    assert notes == []
    np.testing.assert_array_equal(image, grey.astype(np.float32))
    _, colour_notes = to_grey_float(np.dstack([grey, grey, 255 - grey]))
    assert colour_notes == ["colour frames converted to grey"]


def test_fps_override_scale_and_frame_limit(tmp_path):
    path = tmp_path / "g.avi"
    _write(path, [np.full((24, 32, 3), i * 20, np.uint8) for i in range(8)])
    video, fps = read_video(path, fps=60.0, max_frames=5, scale=0.5)
    assert video.shape == (5, 12, 16) and fps == 60.0
    source = VideoFileSource(path, fps=50.0)
    assert isinstance(source, FrameSource)
    with source:
        source.read()
        frame = source.read()
    assert frame.index == 1 and frame.t == pytest.approx(1 / 50.0)


def test_sixteen_bit_frames_are_scaled_to_0_255():
    grey, notes = to_grey_float(np.array([[0, 65535], [32768, 1000]], np.uint16))
    np.testing.assert_allclose(grey, [[0, 255], [127.5, 3.89]], atol=0.01)
    assert notes == ["16-bit frames scaled to 0..255 float"]


def test_missing_unreadable_and_empty_files_are_source_errors(tmp_path):
    with pytest.raises(VideoFileError, match="no such video file"):
        read_video(tmp_path / "nope.mp4")
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(VideoFileError, match="junk.mp4"):
        read_video(junk)
    with pytest.raises(SourceError, match="read\\(\\) before open"):
        VideoFileSource(junk).read()


def test_an_implausible_container_rate_is_refused_unless_fps_is_given(tmp_path):
    path = tmp_path / "fast.y4m"  # YUV4MPEG2: a text header, then FRAME and the Y, U, V planes (4:2:0)
    frame = b"FRAME\n" + bytes(32 * 24) + bytes([128]) * (32 * 24 // 2)
    path.write_bytes(b"YUV4MPEG2 W32 H24 F90000:1 Ip A1:1 C420jpeg\n" + frame * 8)  # a time base, not a rate
    with pytest.raises(VideoFileError, match=r"fast\.y4m: the container gives no usable frame rate .*90000"):
        read_video(path)
    video, fps = read_video(path, fps=120.0)
    assert video.shape == (8, 24, 32) and fps == 120.0
    with VideoFileSource(path, fps=120.0) as source:
        assert source.frame_count == 8


def _grey_clip(rng, n=5, rows=16, cols=256):
    """Grey frames covering every level 0..255 (a ramp per row) plus noise, as uint8 (n, rows, cols)."""
    ramp = np.tile(np.arange(256, dtype=np.uint8)[:cols], (rows, 1))
    return np.stack([np.where(rng.random((rows, cols)) < 0.3, rng.integers(0, 256, (rows, cols)), ramp)
                     for _ in range(n)]).astype(np.uint8)


def test_a_grey_ffv1_file_is_decoded_as_grey_bit_exactly_into_one_float32_array(tmp_path, rng):
    from palpate.sensing.video_writer import write_video

    frames = _grey_clip(rng)
    path = write_video(tmp_path / "grey.mkv", frames, 30.0)
    video, fps = read_video(path)
    assert video.dtype == np.float32 and video.shape == frames.shape and video.flags.c_contiguous
    np.testing.assert_array_equal(video, frames.astype(np.float32))  # the full 0..255 range, no range change
    assert fps == pytest.approx(30.0)
    with VideoFileSource(path) as source:
        assert source.grey_stream
        first, second = source.read(), source.read()
    assert first.image is not second.image  # the decode buffer is reused; the frames handed out are copies
    np.testing.assert_array_equal(first.image, frames[0])
    np.testing.assert_array_equal(second.image, frames[1])


def test_a_colour_file_is_not_taken_for_a_grey_stream(tmp_path):
    path = tmp_path / "c.mkv"
    _write(path, [np.full((24, 32, 3), (0, 0, 255), np.uint8)] * 3)
    with VideoFileSource(path) as source:
        assert not source.grey_stream
        assert source.read().image[0, 0] == pytest.approx(cv2.cvtColor(np.full((1, 1, 3), (0, 0, 255), np.uint8),
                                                                        cv2.COLOR_BGR2GRAY)[0, 0], abs=1.5)


def test_frames_beyond_the_preallocated_ones_grow_the_array_and_are_all_kept(tmp_path, rng, monkeypatch):
    import palpate.sensing.video_file as video_file
    from palpate.sensing.video_writer import write_video

    frames = _grey_clip(rng, n=7)
    path = write_video(tmp_path / "grey.mkv", frames, 30.0)
    monkeypatch.setattr(video_file, "MAX_PREALLOCATED_BYTES", 1)  # room for one frame: the rest must grow it
    video, _ = read_video(path)
    np.testing.assert_array_equal(video, frames.astype(np.float32))
    video, _ = read_video(path, max_frames=3, scale=0.5)
    assert video.shape == (3, 8, 128)
    np.testing.assert_allclose(video[2], cv2.resize(frames[2].astype(np.float32), (128, 8),
                                                    interpolation=cv2.INTER_AREA), atol=1e-4)


def _bgr_path_frames(path) -> np.ndarray:
    """The frames as read before the grey fast path: OpenCV's BGR conversion, then :func:`to_grey_float`."""
    capture = cv2.VideoCapture(str(path))
    assert capture.set(cv2.CAP_PROP_CONVERT_RGB, 1)
    frames = []
    while True:
        ok, image = capture.read()
        if not ok:
            break
        frames.append(to_grey_float(image)[0])
    capture.release()
    return np.stack(frames)


def _lossy_clip(path, fourcc, rng, n=6, rows=48, cols=64):
    """A colour clip through a lossy OpenCV encoder (the decoded frames differ from the written ones)."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 25.0, (cols, rows), True)
    assert writer.isOpened(), f"this OpenCV cannot write {fourcc}"
    for _ in range(n):
        writer.write(rng.integers(0, 256, (rows, cols, 3), dtype=np.uint8))
    writer.release()
    return path


@pytest.mark.parametrize("kind", ["grey FFV1 mkv", "grey FFV1 avi", "colour FFV1", "MJPEG avi", "MPEG-4 mp4"])
def test_read_video_gives_exactly_the_frames_of_the_bgr_to_grey_path(tmp_path, rng, kind):
    from palpate.sensing.video_writer import write_video

    grey = _grey_clip(rng, n=6, rows=16, cols=64)
    if kind.startswith("grey FFV1"):
        path = write_video(tmp_path / ("g.mkv" if "mkv" in kind else "g.avi"), grey, 30.0)
    elif kind == "colour FFV1":
        path = write_video(tmp_path / "c.mkv", np.stack([grey, 255 - grey, grey // 2], axis=-1), 30.0)
    else:
        path = _lossy_clip(tmp_path / ("m.avi" if "MJPEG" in kind else "v.mp4"),
                           "MJPG" if "MJPEG" in kind else "mp4v", rng)
    video, _ = read_video(path)
    expected = _bgr_path_frames(path)
    assert video.dtype == np.float32 and video.shape == expected.shape
    np.testing.assert_array_equal(video, expected)
    with VideoFileSource(path) as source:
        assert source.grey_stream == kind.startswith("grey")  # only 8-bit grey takes the fast path


def test_a_real_h264_clip_is_read_as_the_bgr_to_grey_path_reads_it(shared_data):
    path = shared_data / "evm" / "guitar1sec.mp4"  # H.264, yuv420p: not grey, so it stays on the BGR path
    video, _ = read_video(path)
    np.testing.assert_array_equal(video, _bgr_path_frames(path))
    with VideoFileSource(path) as source:
        assert not source.grey_stream


def _one_go(path, **kwargs):
    """``read_video`` with the split into two halves turned off (every frame read by one capture, in order)."""
    import palpate.sensing.video_file as video_file

    saved = video_file.MIN_SPLIT_FRAMES
    video_file.MIN_SPLIT_FRAMES = 1 << 40
    try:
        return read_video(path, **kwargs)[0]
    finally:
        video_file.MIN_SPLIT_FRAMES = saved


@pytest.fixture
def long_grey_clip(tmp_path, rng, monkeypatch):
    """A 40-frame grey FFV1 clip (key frames every 12) that read_video splits (the minimum lowered to 8)."""
    import palpate.sensing.video_file as video_file
    from palpate.sensing.video_writer import write_video

    monkeypatch.setattr(video_file, "MIN_SPLIT_FRAMES", 8)
    monkeypatch.setattr(video_file, "SEEK_LEAD_FRAMES", 0)  # the middle, frame 20: not a key frame
    frames = _grey_clip(rng, n=40, rows=16, cols=64)
    return write_video(tmp_path / "long.mkv", frames, 30.0), frames


def test_a_grey_clip_decoded_in_two_halves_at_once_is_frame_for_frame_the_one_read_in_order(long_grey_clip,
                                                                                            monkeypatch):
    import palpate.sensing.video_file as video_file

    path, frames = long_grey_clip
    expected = _one_go(path)
    np.testing.assert_array_equal(expected, frames.astype(np.float32))

    def no_reading_on(*args, **kwargs):
        raise AssertionError("the halves were not joined: the first half read on")

    monkeypatch.setattr(video_file, "_decode_all", no_reading_on)
    np.testing.assert_array_equal(read_video(path)[0], expected)
    np.testing.assert_array_equal(read_video(path, max_frames=31)[0], expected[:31])  # the second half stops at 31
    np.testing.assert_array_equal(read_video(path, max_frames=99)[0], expected)


def test_a_second_half_that_starts_on_another_frame_is_dropped_and_the_first_reads_on(long_grey_clip, monkeypatch,
                                                                                     caplog):
    import palpate.sensing.video_file as video_file

    path, _ = long_grey_clip
    expected = _one_go(path)
    init = video_file._SecondHalf.__init__

    def seek_one_frame_early(self, path, start, *args, **kwargs):  # what a container with odd timestamps may do
        init(self, path, start - 1, *args, **kwargs)

    monkeypatch.setattr(video_file._SecondHalf, "__init__", seek_one_frame_early)
    with caplog.at_level(logging.INFO, logger="palpate.sensing.video_file"):
        video, _ = read_video(path)
    np.testing.assert_array_equal(video, expected)
    assert any("reading on in one go" in r.message for r in caplog.records)
