"""Messages of the backend protocol (DESIGN.md, "Backend protocol"): JSON objects, one per line.

Client → backend ops: ``reconstruct``, ``cancel``, ``ping``, ``version``, ``shutdown``.
Client → backend also ``continue`` (go on after a capture check that waits).
Backend → client events: ``started`` (the temporary folder a job writes into), ``check`` (the
capture check's report; ``waiting`` when the job waits for ``continue`` or ``cancel``), ``progress``, ``object``
(a scene.json entry and the absolute paths of its files), ``done``, ``error``, ``version``, ``bye``.
The client adds ``exit`` (the process ended) and ``hang`` (no answer in time) itself.
"""

import json

EVENTS = ("started", "check", "progress", "object", "done", "error", "version", "bye")
FINAL_EVENTS = ("done", "error")


class ProtocolError(ValueError):
    """A line from the backend that is not a protocol message."""


def encode(message: dict) -> str:
    """One protocol line (with the newline); NaN/inf are refused so the other side can parse it."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False) + "\n"


def decode(line: str) -> dict:
    try:
        message = json.loads(line)
    except ValueError as exc:
        raise ProtocolError(f"not JSON: {line[:200]!r}") from exc
    if not isinstance(message, dict) or "event" not in message:
        raise ProtocolError(f"not an event: {line[:200]!r}")
    return message


def reconstruct(job_id: int, input_path: str, output: str, options: dict, overwrite: bool = False) -> dict:
    message = {"id": job_id, "op": "reconstruct", "input": str(input_path), "output": str(output), "options": options}
    if overwrite:
        message["overwrite"] = True
    return message


def cancel(job_id: int) -> dict:
    return {"id": job_id, "op": "cancel"}


def go_on(job_id: int) -> dict:
    return {"id": job_id, "op": "continue"}


def version(request_id: int) -> dict:
    return {"id": request_id, "op": "version"}


def shutdown(request_id: int) -> dict:
    return {"id": request_id, "op": "shutdown"}
