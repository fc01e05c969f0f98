"""An engineer's review and ``apply`` of a proposal from the web faceplate.

The interface process asks the scan process's control socket (:mod:`runtime.control`, its
``proposals`` and ``apply`` ops; the path is the context's ``socket_path``), from the
faceplate's event loop without blocking it (:func:`runtime.control_client.request_async`).
The socket's thread lists the proposals beside the running config
(:mod:`runtime.proposal_files`), and reviews (``dry_run``) or applies one by name
(:meth:`runtime.online_change.Reloader.apply`, as ``smcrt apply`` does) with the source
``web:<user>``: the scan never waits for any of it, and a name the runtime did not list is
refused there, whatever the browser sent.

Each function returns ``(HTTP status, body)``: 200 listed, reviewed, applied (or "no
change"); 409 refused (``message`` as the runtime words it, ``restart``/``issues`` why);
404 a name the runtime does not list for this loop; 503 no control socket, it did not
answer within :data:`TIMEOUT` s, or another review or apply of this server is under way (one
at a time: each loads a configuration in the scan's process, as ``smcrt diff`` does).
"""

from __future__ import annotations

import logging

from runtime.control_client import request_async

log = logging.getLogger("runtime.web")

__all__ = ["TIMEOUT", "apply", "listing", "review"]

TIMEOUT = 60.0
"""Seconds a review or an apply waits for the control socket (it validates the file, then a
scan takes the change: seconds on a loaded machine)."""

_ANSWER = ("ok", "applied", "message", "changes", "restart", "issues", "restart_pending",
           "backup")


async def _ask(face, obj: dict) -> tuple[int, dict]:
    path = face.control_socket
    if path is None:
        return 503, {"ok": False, "message": "this runtime has no control socket "
                     "(interfaces.control_socket or smcrt run --socket): proposals cannot be "
                     "listed or applied from the page"}
    try:
        reply = await request_async(path, obj, TIMEOUT)
    except TimeoutError:
        return 503, {"ok": False, "message": f"the runtime did not answer within {TIMEOUT:g} s "
                     f"(its control socket {path}): applied or not, smcrt status tells"}
    except (OSError, ValueError) as exc:
        return 503, {"ok": False, "message": f"the runtime's control socket {path}: {exc}"}
    if not isinstance(reply, dict):
        return 503, {"ok": False, "message": "the control socket's answer is not an object"}
    if "error" in reply:                 # the socket refused the request itself
        return (404 if reply.get("unlisted") else 503), {"ok": False,
                                                         "message": str(reply["error"])}
    return 200, reply


async def listing(face, loop: str) -> tuple[int, dict]:
    """The proposals for ``loop`` the runtime finds beside its config."""
    code, reply = await _ask(face, {"op": "proposals", "loop": loop})
    if code != 200:
        return code, reply
    return 200, {"ok": True, "proposals": reply.get("proposals", [])}


async def _apply(face, user: str, loop: str, name, dry_run: bool) -> tuple[int, dict]:
    if not isinstance(name, str) or not 0 < len(name) <= 255:
        return 400, {"ok": False, "message": "a proposal is named by its file name"}
    if face.proposal_busy.locked():
        # each one loads and validates a configuration in the scan's process: one at a time
        return 503, {"ok": False, "message": "another review or apply of a proposal is under "
                     "way: try again when it has been answered"}
    async with face.proposal_busy:
        code, reply = await _ask(face, {"op": "apply", "name": name, "loop": loop,
                                        "dry_run": dry_run, "source": f"web:{user}"})
    if code != 200:
        return code, reply
    body = {k: reply[k] for k in _ANSWER if k in reply}
    body["name"] = name
    return (200 if reply.get("ok") else 409), body


async def review(face, user: str, loop: str, name) -> tuple[int, dict]:
    """What applying ``name`` would change (the dry run), or why it would be refused."""
    return await _apply(face, user, loop, name, True)


async def apply(face, user: str, loop: str, name) -> tuple[int, dict]:
    """Apply the listed proposal ``name`` as ``web:<user>``; the runtime's answer."""
    code, body = await _apply(face, user, loop, name, False)
    (log.info if code == 200 else log.warning)("web: %s applies %s on %s: %s", user, name,
                                               loop, body.get("message"))
    return code, body
