"""Frame input/output: every input kind, selection, fields, damaged and bad input, constant memory."""

from __future__ import annotations

import gc
import logging
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.errors import InputError
from pileimg.io import Frame, FrameReader, field_row_to_frame_row, read_frames, write_frames, write_video
from pileimg.io.frames import VIDEO_CODECS

H, W = 48, 64


def level(k: int) -> int:
    """Grey level that identifies frame k even after lossy coding."""
    return 20 + 12 * k


def make_frame(k: int, shape: tuple[int, int] = (H, W)) -> np.ndarray:
    img = np.full(shape, level(k), dtype=np.uint8)
    img[::2] += 3  # interlace-like row pattern, so that fields differ
    return img


def identify(img: np.ndarray) -> int:
    return int(round((float(img.mean()) - 1.5 - 20) / 12))


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("videos")
    out = {}
    for ext in (".avi", ".mkv", ".mp4", ".mpg"):
        out[ext] = write_video((make_frame(k) for k in range(12)), d / f"v{ext}", fps=25.0)
    # DV can only be written at PAL size
    out[".dv"] = write_video((make_frame(k, (576, 720)) for k in range(4)), d / "v.dv", fps=25.0)
    return out


# --- videos ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("decoder", ["pyav", "opencv"])
@pytest.mark.parametrize("ext", [".avi", ".mkv", ".mp4", ".mpg", ".dv"])
def test_video_kinds_round_trip(videos: dict[str, Path], ext: str, decoder: str) -> None:
    reader = FrameReader(videos[ext], decoder=decoder)
    frames = list(reader)
    n = 4 if ext == ".dv" else 12
    assert reader.kind == "video" and reader.decoded_by == decoder
    assert [f.index for f in frames] == list(range(n))
    assert all(f.field is None and f.image.dtype == np.uint8 and f.image.ndim == 2 for f in frames)
    assert [identify(f.image) for f in frames] == list(range(n))  # decoded in order, none skipped
    assert reader.last_good_index == n - 1 and not reader.truncated
    assert reader.n_yielded == n


def test_lossless_mkv_is_exact(videos: dict[str, Path]) -> None:
    assert VIDEO_CODECS[".mkv"] == "FFV1"
    for decoder in ("pyav", "opencv"):
        for f in FrameReader(videos[".mkv"], decoder=decoder):
            np.testing.assert_array_equal(f.image, make_frame(f.index))


@pytest.mark.parametrize("ext", [".avi", ".mp4", ".mpg", ".dv"])
def test_pyav_luma_is_opencv_grey_to_a_level_or_two(tmp_path: Path, ext: str) -> None:
    """PyAV's grey is the luma plane (range-expanded for MPEG range); OpenCV's goes through BGR and loses a level."""
    rng = np.random.default_rng(4)
    shape = (576, 720) if ext == ".dv" else (120, 160)
    smooth = cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.uint8), (0, 0), 3)
    src = [np.clip(smooth.astype(int) * 3 - 200 + 10 * k, 0, 255).astype(np.uint8) for k in range(5)]
    path = write_video(src, tmp_path / f"v{ext}")
    a = [f.image for f in FrameReader(path, decoder="pyav")]
    b = [f.image for f in FrameReader(path, decoder="opencv")]
    assert len(a) == len(b) == 5
    for x, y, s in zip(a, b, src):
        assert np.abs(x.astype(int) - y).max() <= 3
        inner = (s > 20) & (s < 235)  # away from clipping
        err_av, err_cv = (np.abs(v.astype(int) - s)[inner].mean() for v in (x, y))
        assert err_av <= err_cv + 0.1  # the luma is as close to the source as OpenCV's grey, or closer


def test_unknown_decoder_and_threads(videos: dict[str, Path]) -> None:
    with pytest.raises(InputError, match="decoder must be one of"):
        FrameReader(videos[".avi"], decoder="gstreamer")
    with pytest.raises(InputError, match="threads must be"):
        FrameReader(videos[".avi"], threads=-1)
    with_threads = [f.image for f in FrameReader(videos[".avi"], threads=0)]
    without = [f.image for f in FrameReader(videos[".avi"], threads=1)]
    assert all(np.array_equal(x, y) for x, y in zip(with_threads, without))


def test_colour_video_is_rgb(tmp_path: Path) -> None:
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 200  # red in RGB
    p = write_video([img] * 3, tmp_path / "c.mkv")
    frames = list(FrameReader(p, gray=False))
    assert frames[0].image.shape == (H, W, 3)
    np.testing.assert_array_equal(frames[0].image, img)


@pytest.mark.parametrize("ext", [".avi", ".mkv"])
def test_video_selection(videos: dict[str, Path], ext: str) -> None:
    got = [(f.index, identify(f.image)) for f in FrameReader(videos[ext], start=2, stop=11, step=3)]
    assert got == [(k, k) for k in range(2, 11, 3)]


@given(start=st.integers(0, 14), stop=st.one_of(st.none(), st.integers(0, 14)), step=st.integers(1, 5))
@settings(max_examples=15, deadline=None)
def test_selection_matches_range(tmp_path_factory: pytest.TempPathFactory, start: int, stop: int | None,
                                 step: int) -> None:
    d = _sequence_dir(tmp_path_factory)
    expected = list(range(12))[start:stop:step]
    if not expected:
        with pytest.raises(InputError, match="no frames selected"):
            list(FrameReader(d, start=start, stop=stop, step=step))
        return
    got = [f.index for f in FrameReader(d, start=start, stop=stop, step=step)]
    assert got == expected


_SEQ: dict[str, Path] = {}


def _sequence_dir(factory: pytest.TempPathFactory) -> Path:
    if "d" not in _SEQ:
        d = factory.mktemp("seq")
        # names that sort differently as text and as numbers
        for k in range(12):
            cv2.imwrite(str(d / f"img{k}.png"), make_frame(k))
        (d / "notes.txt").write_text("not an image")
        _SEQ["d"] = d
    return _SEQ["d"]


def test_fields_split(videos: dict[str, Path]) -> None:
    frames = list(FrameReader(videos[".mkv"], stop=3, fields=True))
    assert [(f.index, f.field) for f in frames] == [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0), (2, 1)]
    for f in frames:
        full = make_frame(f.index)
        assert f.image.shape == (H // 2, W)  # half height, not line-doubled
        np.testing.assert_array_equal(f.image, full[f.field::2])
    assert field_row_to_frame_row(3.25, 1) == 7.5
    assert field_row_to_frame_row(3.25, 0) == 6.5
    with pytest.raises(InputError):
        field_row_to_frame_row(1.0, 2)


# --- damaged video ---------------------------------------------------------------------------------
@pytest.mark.parametrize("decoder", ["pyav", "opencv"])
@pytest.mark.parametrize("ext", [".avi", ".mkv", ".dv"])
def test_truncated_video_read_to_last_good_frame(tmp_path: Path, ext: str, decoder: str,
                                                 caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(1)
    shape = (576, 720) if ext == ".dv" else (120, 160)
    n = 6 if ext == ".dv" else 20
    # noisy frames, so that every frame takes many bytes and a cut lands inside the stream
    src = [np.clip(rng.normal(level(k), 20, shape), 0, 255).astype(np.uint8) for k in range(n)]
    full = write_video(src, tmp_path / f"full{ext}")
    whole = [f.image for f in FrameReader(full, decoder=decoder)]
    data = full.read_bytes()
    cut = tmp_path / f"cut{ext}"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    reader = FrameReader(cut, decoder=decoder)
    with caplog.at_level(logging.WARNING, logger="pileimg.io.frames"):
        frames = list(reader)
    assert reader.truncated
    # raw DV has no header count: it is inferred from the size, and the partial last frame gives it away
    assert reader.expected_count == (-(-len(data) * 6 // 10 // 144000) if ext == ".dv" else n)
    assert 0 < len(frames) < n
    assert reader.last_good_index == frames[-1].index == len(frames) - 1
    for f in frames:  # every frame kept is intact: equal to the decode of the complete file
        np.testing.assert_array_equal(f.image, whole[f.index])
    assert any("last good frame" in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)


@pytest.mark.parametrize("decoder", ["pyav", "opencv"])
def test_damaged_middle_stops_before_the_gap(tmp_path: Path, decoder: str, caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(2)
    src = [np.clip(rng.normal(level(k), 20, (120, 160)), 0, 255).astype(np.uint8) for k in range(20)]
    full = write_video(src, tmp_path / "full.mkv")
    data = bytearray(full.read_bytes())
    n = len(data)
    data[n // 2: n // 2 + n // 50] = bytes(n // 50)  # zero 2% in the middle: the decoder loses frames there
    bad = tmp_path / "bad.mkv"
    bad.write_bytes(bytes(data))
    reader = FrameReader(bad, decoder=decoder)
    with caplog.at_level(logging.WARNING, logger="pileimg.io.frames"):
        frames = list(reader)
    assert reader.truncated and 0 < len(frames) < 12
    assert [f.index for f in frames] == list(range(len(frames)))
    for f in frames:  # no frame with a wrong number or damaged pixels
        np.testing.assert_array_equal(f.image, src[f.index])
    assert any(w in r.getMessage() for r in caplog.records for w in ("missing", "stopped", "decoder failed"))


def test_unopenable_video(tmp_path: Path) -> None:
    p = tmp_path / "junk.avi"
    p.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(InputError, match="cannot open video"):
        list(FrameReader(p))


# --- images ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("ext", [".png", ".bmp", ".tif", ".jpg"])
def test_single_image(tmp_path: Path, ext: str) -> None:
    img = make_frame(3)
    p = tmp_path / f"one{ext}"
    assert cv2.imwrite(str(p), img)
    reader = FrameReader(p)
    frames = list(reader)
    assert reader.kind == "image" and len(frames) == 1 and frames[0].index == 0
    if ext == ".jpg":
        assert np.abs(frames[0].image.astype(int) - img).max() <= 4
    else:
        np.testing.assert_array_equal(frames[0].image, img)


def test_colour_image_rgb_and_gray(tmp_path: Path) -> None:
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 2] = 210  # red, in OpenCV's BGR order
    p = tmp_path / "red.png"
    cv2.imwrite(str(p), bgr)
    rgb = next(iter(FrameReader(p, gray=False))).image
    assert rgb.shape == (H, W, 3) and rgb[0, 0].tolist() == [210, 0, 0]
    grey = next(iter(FrameReader(p))).image
    assert grey.shape == (H, W) and abs(int(grey[0, 0]) - round(0.299 * 210)) <= 1


def test_sixteen_bit_image_scaled(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    img = np.full((H, W), 257 * 100, np.uint16)
    p = tmp_path / "deep.png"
    cv2.imwrite(str(p), img)
    with caplog.at_level(logging.WARNING, logger="pileimg.io.frames"):
        out = next(iter(FrameReader(p))).image
    assert out.dtype == np.uint8 and np.all(out == 100)
    assert any("16-bit" in r.getMessage() for r in caplog.records)


def test_sequence_sorted_by_name_naturally(tmp_path_factory: pytest.TempPathFactory) -> None:
    d = _sequence_dir(tmp_path_factory)
    reader = FrameReader(d)
    frames = list(reader)
    assert reader.kind == "sequence"
    assert [identify(f.image) for f in frames] == list(range(12))  # img2 before img10; notes.txt ignored
    assert reader.expected_count == 12


def test_multipage_tiff(tmp_path: Path) -> None:
    tifffile = pytest.importorskip("tifffile")
    p = tmp_path / "stack.tif"
    tifffile.imwrite(p, np.stack([make_frame(k) for k in range(7)]))
    reader = FrameReader(p, start=1, step=2)
    frames = list(reader)
    assert reader.kind == "tiff" and reader.expected_count == 7
    assert [f.index for f in frames] == [1, 3, 5]
    for f in frames:
        np.testing.assert_array_equal(f.image, make_frame(f.index))


# --- bad input -------------------------------------------------------------------------------------
def test_empty_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no image files"):
        FrameReader(tmp_path)
    (tmp_path / "readme.txt").write_text("x")
    with pytest.raises(InputError, match="no image files"):
        FrameReader(tmp_path)


def test_mixed_sizes_named(tmp_path: Path) -> None:
    cv2.imwrite(str(tmp_path / "a1.png"), make_frame(0))
    cv2.imwrite(str(tmp_path / "a2.png"), make_frame(1))
    cv2.imwrite(str(tmp_path / "a3.png"), make_frame(2, (H + 2, W)))
    reader = FrameReader(tmp_path)
    it = iter(reader)
    assert next(it).index == 0 and next(it).index == 1
    with pytest.raises(InputError, match=r"a3\.png.*differs"):
        next(it)


def test_missing_unknown_and_corrupt(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        FrameReader(tmp_path / "nope.avi")
    odd = tmp_path / "data.xyz"
    odd.write_bytes(b"1")
    with pytest.raises(InputError, match="unknown file type"):
        FrameReader(odd)
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png at all")
    with pytest.raises(InputError, match="cannot read image"):
        list(FrameReader(bad))
    badtif = tmp_path / "bad.tif"
    badtif.write_bytes(b"II*\x00garbage")
    with pytest.raises(InputError, match="TIFF"):
        FrameReader(badtif)


@pytest.mark.parametrize("kw", [dict(start=-1), dict(step=0), dict(stop=-2), dict(start=1.5)])
def test_bad_selection(videos: dict[str, Path], kw: dict) -> None:
    with pytest.raises(InputError):
        FrameReader(videos[".avi"], **kw)


def test_selection_past_the_end(videos: dict[str, Path]) -> None:
    with pytest.raises(InputError, match="no frames selected"):
        list(read_frames(videos[".avi"], start=50))


# --- memory ----------------------------------------------------------------------------------------
def test_constant_memory(tmp_path: Path) -> None:
    shape = (240, 320)
    frame_bytes = shape[0] * shape[1]
    p = write_video((make_frame(k % 15, shape) for k in range(150)), tmp_path / "long.mkv")
    reader = FrameReader(p)
    gc.collect()
    tracemalloc.start()
    try:
        n = 0
        for f in reader:
            n += 1
            assert f.image.shape == shape
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert n == 150
    # at most a handful of frames alive at once (150 would be 11 MB)
    assert peak < 8 * frame_bytes * 3, peak
    held = [v for v in vars(reader).values() if isinstance(v, (list, tuple, np.ndarray)) and len(v) > 3
            and not all(isinstance(x, Path) for x in v)]
    assert held == [], "the reader must not keep frames"


# --- writers ---------------------------------------------------------------------------------------
def test_write_video_errors_and_atomicity(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no frames"):
        write_video([], tmp_path / "e.avi")
    with pytest.raises(InputError, match="no default codec"):
        write_video([make_frame(0)], tmp_path / "e.xyz")
    with pytest.raises(InputError, match="frame 1 has size"):
        write_video([make_frame(0), make_frame(1, (H, W + 2))], tmp_path / "m.avi")
    with pytest.raises(InputError, match="cannot write"):
        write_video([make_frame(0)], tmp_path / "small.dv")  # DV needs 720 x 576
    with pytest.raises(InputError, match="uint8"):
        write_video([np.zeros((H, W), np.float32)], tmp_path / "f.avi")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no partial files left behind


def test_write_frames_round_trip(tmp_path: Path) -> None:
    frames = [Frame(index=k, image=make_frame(k), field=None, source="x") for k in (3, 5)]
    paths = write_frames(frames, tmp_path / "out", "f_{index:03d}.png")
    assert [p.name for p in paths] == ["f_003.png", "f_005.png"]
    back = list(FrameReader(tmp_path / "out"))
    for f, src in zip(back, frames):
        np.testing.assert_array_equal(f.image, src.image)
    fields = list(FrameReader(tmp_path / "out", fields=True))
    paths = write_frames(fields, tmp_path / "fields", "f_{index}_{field}.bmp")
    assert [p.name for p in paths] == ["f_0_0.bmp", "f_0_1.bmp", "f_1_0.bmp", "f_1_1.bmp"]
    with pytest.raises(InputError, match="extension"):
        write_frames(frames, tmp_path / "out", "f_{index}.gif")
