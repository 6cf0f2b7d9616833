"""The one adapter around onnxruntime: open a model file as a CPU session, or say clearly why not.

Every model of the engine (ball detector, pose, release net) is a file on disk that the user gave or
an explicit install command wrote; a missing or broken file is a ``ModelError`` with a fix, never an
onnxruntime traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from worker.pipeline.errors import ModelError

#: The models shipped with (or installed into) the package: worker/models/.
SHIPPED_MODELS_DIR = Path(__file__).resolve().parents[1] / "models"


def open_session(path: str | Path, what: str, missing_hint: str, threads: int | None = None) -> Any:
    """An ``onnxruntime.InferenceSession`` on the CPU.

    Args:
        path: the .onnx file.
        what: how the message names it ("ball model", "pose model", ...).
        missing_hint: what to do when the file is absent (appended to "... not found; ").
        threads: intra-op threads (None: onnxruntime's default).

    Raises:
        ModelError: the file is missing or not a loadable ONNX model.
    """
    import onnxruntime as ort

    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{what} '{p}' not found; {missing_hint}")
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    # No busy-waiting worker threads: on a small shared CPU they steal the decoder's cores.
    opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if threads:
        opts.intra_op_num_threads = threads
    try:
        return ort.InferenceSession(str(p), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors for a bad file
        raise ModelError(f"{what} '{p}' is not a loadable ONNX file: {exc}") from exc
