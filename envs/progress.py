"""Progress reporting shared by the long-running jobs: tqdm bars that can be switched off, and
warnings printed once through ``tqdm.write`` so they neither break a bar nor get lost."""

from __future__ import annotations

import sys
import warnings
from typing import Any, Callable, Optional


def bar(total: Optional[int] = None, desc: str = "", unit: str = "it", enabled: bool = True, **kw: Any):
    """A tqdm progress bar on stderr (a disabled one when ``enabled`` is false)."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled, dynamic_ncols=True, **kw)


def write(msg: str) -> None:
    """Print a line to stderr without breaking an active progress bar."""
    from tqdm import tqdm

    tqdm.write(msg, file=sys.stderr)


def call_reporting_warnings(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, with the warnings it raises printed once each through
    ``tqdm.write`` (to stderr)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    seen = set()
    for w in caught:
        text = str(w.message)
        if text not in seen:
            seen.add(text)
            write(f"warning: {text}")
    return out
