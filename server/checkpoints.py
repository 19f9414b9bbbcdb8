"""What the server checks of an uploaded checkpoint before it keeps it.

A checkpoint (worker/checkpoints.py) is the training state a re-leased trial resumes from, so
one that cannot be resumed must not replace one that can. The server reads two small parts of
it, within the container's bounds and without torch (worker/artifact.py): meta.json (which
study, trial and step it says it is of) and the safetensors header of the model's state (the
policy network's layout: tensor names, dtypes, shapes). Pure: bytes in, a header out; the store
compares it with the trial's row.
"""

from __future__ import annotations

from dataclasses import dataclass

from autorl.worker.artifact import ArtifactError, policy_layout, read_checkpoint_meta

from .errors import InvalidArgumentError

__all__ = ["CheckpointHeader", "read_header"]


@dataclass(frozen=True)
class CheckpointHeader:
    study_id: int
    trial_id: int
    step: int
    layout: str  # artifact.policy_layout: equal layouts load into the same model


def read_header(content: bytes) -> CheckpointHeader:
    """InvalidArgumentError (a 422) for anything but a readable autorl checkpoint."""
    try:
        meta = read_checkpoint_meta(content)
        layout = policy_layout(content)
    except ArtifactError as exc:
        raise InvalidArgumentError(f"not a checkpoint this server keeps: {exc}") from None
    return CheckpointHeader(meta["study_id"], meta["trial_id"], meta["step"], layout)
