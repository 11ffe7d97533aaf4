"""Injective keys: names and numbers encoded so that no two different tuples meet.

A seed or a cache key derived from several names must never be the same for two
different tuples of names, e.g. ``("ab", "c")`` and ``("a", "bc")``, or names that hold
the separator. :func:`encode_parts` length-prefixes every part (and tags its type);
:func:`path_component` turns a name into one folder / file name, itself when it is a
plain name (so existing on-disk layouts keep their paths), a hash otherwise.
"""

from __future__ import annotations

import hashlib
import re
from typing import Any

__all__ = ["encode_parts", "path_component"]

_PLAIN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]{0,127}")


def encode_parts(*parts: Any) -> bytes:
    """An unambiguous byte string for a tuple of ``str`` / ``bytes`` / ``int`` parts.

    Each part is written as a type tag, its byte length (8 bytes) and its bytes, after
    the number of parts, so the encoding is injective over tuples.

    Examples:
        >>> encode_parts("ab", "c") == encode_parts("a", "bc")
        False
        >>> encode_parts("a|b") == encode_parts("a", "b"), encode_parts(1) == encode_parts("1")
        (False, False)
    """
    out = [len(parts).to_bytes(8, "little")]
    for p in parts:
        if isinstance(p, bool) or not isinstance(p, (str, bytes, int)):
            raise TypeError(f"key parts must be str, bytes or int, got {p!r} ({type(p).__name__})")
        if isinstance(p, str):
            tag, data = b"s", p.encode("utf-8", "surrogatepass")
        elif isinstance(p, bytes):
            tag, data = b"b", p
        else:
            tag, data = b"i", str(int(p)).encode()
        out += [tag, len(data).to_bytes(8, "little"), data]
    return b"".join(out)


def path_component(name: Any) -> str:
    """``name`` as one path component: itself if plain, else ``"~"`` and a SHA-256.

    A plain name starts with a letter or digit and holds letters, digits and
    ``._+-`` (at most 128 characters): task ids and hex fingerprints stay as they
    are. Any other name (a ``/``, ``..``, a space, an empty name) becomes ``"~"`` and
    the SHA-256 of its UTF-8 bytes, which no plain name can be: two different names
    never share a component, and an old entry under a raw unusual name is never read
    for another name.

    Examples:
        >>> path_component("PushCube-v1")
        'PushCube-v1'
        >>> path_component("a/b") == path_component("a%2Fb"), path_component("..")[:1]
        (False, '~')
    """
    name = str(name)
    if _PLAIN.fullmatch(name):
        return name
    return "~" + hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()
