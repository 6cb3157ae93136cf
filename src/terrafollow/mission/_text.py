"""Bytes -> text for the text formats, with errors naming the line of the first bad byte."""

from __future__ import annotations

from terrafollow.errors import MissionError

# The largest mission document read (a file, or the KML inside a KMZ): a survey .plan or a long GPX
# track is a few MB; parsing holds several times the document in memory, so this bounds that too.
MAX_DOCUMENT_BYTES = 64 << 20


def _line_of(data: bytes, offset: int) -> int:
    return data.count(b"\n", 0, offset) + 1


def decode_text(data: bytes, path: str, what: str) -> str:
    """UTF-8 text of ``data`` (a leading BOM is dropped); MissionError for binary or non-UTF-8 bytes.

    ``what`` names the expected format in the message ("QGC WPL text", "JSON plan", ...).
    """
    nul = data.find(b"\x00")
    if nul >= 0:
        raise MissionError(f"binary data (NUL byte at offset {nul}), not a {what} file", path=path, location=f"line {_line_of(data, nul)}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MissionError(
            f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}), not a {what} file",
            path=path, location=f"line {_line_of(data, exc.start)}") from None


def parse_float(text: str, what: str, path: str, location: str, decimal_comma: bool = False) -> float:
    """``float(text)`` (``,`` as the decimal mark if ``decimal_comma``), or a MissionError naming
    the file, the line or item, the field and the text as the user wrote it."""
    try:
        return float(text.replace(",", ".") if decimal_comma else text)
    except ValueError:
        raise MissionError(f"{what} {text!r} is not a number", path=path, location=location) from None


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) as one space: a name fit for a one-line message."""
    return " ".join(text.split())
