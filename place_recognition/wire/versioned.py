"""Reading a versioned JSON document (`{"schema": ..., "version": ..., ...}`), shared by the wire formats.

Each format names its schema, the versions its reader understands and the error class its callers
catch (`decisions.MessageError`, `sift.ProtocolError`); every refusal is one line naming the problem."""
from __future__ import annotations

import json


def load_versioned(text: str, schema: str, versions: tuple[int, int], error: type[Exception],
                   reader: str = 'this decoder') -> dict:
    """The JSON object in `text` when its `schema` is `schema` and its `version` an integer in
    `versions` (first, last; inclusive), else `error(one line)`. `reader` names who refuses a version."""
    try:
        doc = json.loads(text)
    except (TypeError, ValueError) as e:
        raise error(f'not JSON ({e})') from None
    if not isinstance(doc, dict) or doc.get('schema') != schema:
        found = doc.get('schema') if isinstance(doc, dict) else type(doc).__name__
        raise error(f'expected a {schema} document, got {found!r}')
    version, (first, last) = doc.get('version'), versions
    if isinstance(version, bool) or not isinstance(version, int) or not first <= version <= last:
        reads = f'{first}..{last}' if first < last else f'version {last}'
        raise error(f'{schema} version {version!r} is not readable by {reader} (reads {reads})')
    return doc
