"""A study as a file, out and in: GET /studies/{id}/export and POST /studies/import (the
format: client/study_file.py; its reading and writing: api/study_file.py)."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from typing import IO, Annotated

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from autorl.client import models as wire
from autorl.client import study_file as sf

from ...errors import UnsupportedMediaTypeError
from ...store import Store
from .. import study_file
from ..deps import SettingsDep, StoreDep, SuggesterDep
from ..errors import responses
from ..params import StudyId

router = APIRouter(prefix="/studies", tags=["studies"])
# An import's body is kept in memory up to this size, in a temporary file past it.
SPOOL_IN_MEMORY = 16 << 20
CHUNK = 64 << 10  # bytes of the export sent at a time
# Content types an import takes: JSON Lines under its registered-in-practice names.
IMPORT_TYPES = (sf.MEDIA_TYPE, "application/jsonl")
_FILE = {"schema": {"type": "string", "description": "a study file: JSON Lines"}}


@router.get(
    "/{study_id}/export",
    response_class=StreamingResponse,
    responses={
        200: {"description": "the study file", "content": {sf.MEDIA_TYPE: _FILE}},
        **responses(404, 422),
    },
)
def export_study(
    study_id: StudyId,
    store: StoreDep,
    artifacts: Annotated[
        bool, Query(description="include the trials' policies (base64, with their sha256)")
    ] = False,
) -> StreamingResponse:
    """The study, its trials, their learning curves and (with `artifacts`) their policies as a
    study file (README: "Moving a study"), streamed as it is read, a page of trials at a time.
    A file that lacks its last line (`"kind": "end"`) was cut off."""
    records = store.export_study(study_id, artifacts=artifacts)
    return StreamingResponse(
        _chunks(study_file.write(records, artifacts=artifacts)),
        media_type=sf.MEDIA_TYPE,
        headers={"Content-Disposition": f'attachment; filename="study-{study_id}.jsonl"'},
    )


def _chunks(pieces: Iterator[bytes]) -> Iterator[bytes]:
    """Lines joined into pieces of about CHUNK bytes: each piece is a hop to a thread (the
    store reads there) and a message to the connection, far too many for one per line."""
    held: list[bytes] = []
    size = 0
    for piece in pieces:
        held.append(piece)
        size += len(piece)
        if size >= CHUNK:
            yield b"".join(held)
            held, size = [], 0
    if held:
        yield b"".join(held)


@router.post(
    "/import",
    status_code=201,
    response_model=wire.Study,
    responses=responses(409, 413, 415, 422),
    openapi_extra={"requestBody": {"content": {sf.MEDIA_TYPE: _FILE}, "required": True}},
)
async def import_study(
    request: Request,
    store: StoreDep,
    suggester: SuggesterDep,
    settings: SettingsDep,
    name: Annotated[
        str | None,
        Query(min_length=1, max_length=200, description="the new study's name, not the file's"),
    ] = None,
) -> wire.Study:
    """Create a study from a study file (the body, `Content-Type: application/x-ndjson`), with
    its trials, curves and policies, in one transaction: all of it, or nothing and a 422 that
    names the first bad line (a policy whose sha256 does not match included), or a 409 when
    the name is taken (give `name`). The body may be up to AUTORL_MAX_IMPORT_BYTES; each line
    of it within AUTORL_MAX_BODY_BYTES, an artifact's within AUTORL_MAX_ARTIFACT_BYTES."""
    given = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if given not in IMPORT_TYPES:
        raise UnsupportedMediaTypeError(
            f"send the study file as JSON Lines, with Content-Type: {sf.MEDIA_TYPE} "
            f"(got {given or 'none'})"
        )
    limits = study_file.Limits(
        line_bytes=settings.max_body_bytes, artifact_bytes=settings.max_artifact_bytes
    )
    with tempfile.SpooledTemporaryFile(max_size=SPOOL_IN_MEMORY) as spool:
        async for chunk in request.stream():
            await run_in_threadpool(spool.write, chunk)
        study = await run_in_threadpool(_import, store, spool, limits, name)
    suggester.refresh_later(store, study.id)
    return study


def _import(
    store: Store, spool: IO[bytes], limits: study_file.Limits, name: str | None
) -> wire.Study:
    # Every line is checked before the write transaction begins: nothing refused, and nothing
    # slow (a policy's digest), happens while the database is locked.
    spool.seek(0)
    for _ in study_file.read(spool, limits, name=name):
        pass
    spool.seek(0)
    return store.import_study(study_file.read(spool, limits, name=name, again=True))
