"""Readers: PNG/TIFF/JPEG, OpenEXR and camera raw files into a :class:`Frame`."""

from camnoise.io.readers import RAW_SUFFIXES, Frame, read_image, read_raw, read_stack

__all__ = ["RAW_SUFFIXES", "Frame", "read_image", "read_raw", "read_stack"]
