"""An exception as one line of text, for the one-line errors of the CLI, the model loader, the bag reader
and the nodes' logs."""
from __future__ import annotations


def one_line(error: BaseException, *, with_type: bool = False, whole: bool = False) -> str:
    """`error`'s message on one line; the type name when the message is empty.

    The message is OpenCV's own (`cv2.error.err`, without the file and line OpenCV prepends) when the
    error carries one, else `str(error)`. By default only its first non-blank line is kept (a traceback
    or a usage block below the first line is noise in a one-line error); `whole` keeps every line,
    joined with single spaces (for messages whose second line is the point). `with_type` prefixes the
    type name (`KeyError: 'x'`), for errors of libraries whose messages do not say what went wrong.
    """
    text = str(getattr(error, 'err', None) or error).strip()
    if whole:
        text = ' '.join(text.split())
    elif text:
        text = text.splitlines()[0].strip()
    if not text:
        return type(error).__name__
    return f'{type(error).__name__}: {text}' if with_type else text
