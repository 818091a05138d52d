"""File and video input/output. Only this subpackage touches files and OpenCV video."""

from pileimg.io.atomic import atomic_path, write_bytes_atomic, write_json_atomic, write_text_atomic
from pileimg.io.tables import read_profiles, read_table, write_profiles, write_table
from pileimg.io.tables import CsvAppendWriter, CsvTableWriter
from pileimg.io.files import load_npz, read_text, read_toml, save_npz
from pileimg.io.frames import Frame, FrameReader, FrameSelection, field_row_to_frame_row, read_frames, write_frames, write_video

__all__ = [
    "atomic_path",
    "write_bytes_atomic",
    "write_json_atomic",
    "write_text_atomic",
    "read_profiles",
    "read_table",
    "write_profiles",
    "write_table",
    "CsvTableWriter",
    "CsvAppendWriter",
    "load_npz",
    "read_text",
    "read_toml",
    "save_npz",
    "Frame",
    "FrameReader",
    "FrameSelection",
    "field_row_to_frame_row",
    "read_frames",
    "write_frames",
    "write_video",
]
