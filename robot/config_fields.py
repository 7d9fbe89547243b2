"""Field helpers for the typed configs of every layer (kernels' TrackingConfig as much as learn's trainers).

:func:`added_later` marks a field added after run folders were made with its config: the pipeline's config hash
(learn/app/pipeline/rundir.py) leaves such a field out while it holds its default, at any depth of the nested stage
configs, so those folders still resume. It lives here, below kernels and learn, so that a kernel's config can use it.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

HASH_NEUTRAL = "hash_neutral"
"""Metadata key of a config field made with :func:`added_later`."""


def added_later(default: Any) -> Any:
    """A config field added after run folders were made with its config. At this default, which must do what the code
    did before the field existed, the pipeline's config hash leaves the field out, so those folders still resume
    (learn/app/pipeline/rundir.py); any other value is another configuration."""
    return field(default=default, metadata={HASH_NEUTRAL: True})
