"""Path and query parameters, bounded where they are stored or looked up: both backends keep ids,
steps and counts in 32-bit INTEGER columns, so anything wider is refused (422) the same way on
each, before it reaches the database."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query

from autorl.client.models import INT32_MAX

StudyId = Annotated[int, Path(ge=1, le=INT32_MAX, description="the study's id")]
TrialId = Annotated[int, Path(ge=1, le=INT32_MAX, description="the trial's id")]
Offset = Annotated[int, Query(ge=0, le=INT32_MAX)]
Limit = Annotated[int, Query(ge=1, le=1000)]
