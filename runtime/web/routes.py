"""The web faceplate's aiohttp application: routes, login, CSRF checks, live events.

Every handler runs on the faceplate's event loop (:class:`runtime.web.app.WebFaceplate`);
see that module for the routes and their answers.
"""

from __future__ import annotations

import asyncio
import html
import json
import logging
import math
import secrets

from aiohttp import web

from runtime.web import proposals
from runtime.web.app import ACTIONS, LOGIN_COOKIE, MAX_BODY, SESSION_COOKIE, dumps
from runtime.web.auth import ANONYMOUS, MAY, Session, same_token

log = logging.getLogger("runtime.web")

__all__ = ["build_app"]

CSP = ("default-src 'self'; img-src 'self' data:; object-src 'none'; frame-ancestors 'none'; "
       "base-uri 'none'; form-action 'self'")


def _json(status: int, body) -> web.Response:
    return web.Response(status=status, text=dumps(body), content_type="application/json")


def build_app(face) -> web.Application:
    """The application of the faceplate ``face``."""
    secure = face.scheme == "https"

    def cookie(resp: web.StreamResponse, name: str, value: str, http_only: bool = True) -> None:
        resp.set_cookie(name, value, httponly=http_only, samesite="Strict", secure=secure,
                        path="/")

    def session_of(request: web.Request) -> Session | None:
        """The request's session: a login, else an anonymous viewer when allowed."""
        s = face.sessions.get(request.cookies.get(SESSION_COOKIE))
        if s is None and face.allow_anonymous:
            return Session("", ANONYMOUS, "viewer", "", math.inf)
        return s

    @web.middleware
    async def headers(request: web.Request, handler):
        try:
            resp = await handler(request)
        except web.HTTPException as exc:
            resp = exc
        if not resp.prepared:
            resp.headers.setdefault("Content-Security-Policy", CSP)
            resp.headers.setdefault("X-Content-Type-Options", "nosniff")
            resp.headers.setdefault("Referrer-Policy", "no-referrer")
            resp.headers.setdefault("Cache-Control", "no-store")
        if isinstance(resp, web.HTTPException):
            raise resp
        return resp

    def page(name: str, **subst) -> web.Response:
        text = face.static(name)[0].decode()
        for k, v in subst.items():
            text = text.replace("{{" + k + "}}", html.escape(v))
        return web.Response(text=text, content_type="text/html")

    # -- pages -----------------------------------------------------------------------------
    async def index(request: web.Request):
        if session_of(request) is None:
            raise web.HTTPSeeOther("/login")
        return page("index.html")

    async def login_form(request: web.Request, message: str = "", status: int = 200):
        token = secrets.token_urlsafe(24)
        resp = page("login.html", csrf=token, message=message)
        resp.set_status(status)
        cookie(resp, LOGIN_COOKIE, token)
        return resp

    async def login(request: web.Request):
        form = await request.post()
        if not same_token(form.get("csrf"), request.cookies.get(LOGIN_COOKIE)):
            return await login_form(request, "The login form expired: try again.", 403)
        user, password = str(form.get("user", "")), str(form.get("password", ""))
        address = request.remote or "?"
        ok = await face.logins.check(address, user, password)
        if not ok:
            return await login_form(request, "Login refused: wrong user name or password "
                                    "(or too many failed logins: wait).", 401)
        s = face.sessions.new(user, face.logins.role(user) or "viewer")
        resp = web.HTTPSeeOther("/")
        cookie(resp, SESSION_COOKIE, s.id)
        resp.del_cookie(LOGIN_COOKIE, path="/")
        log.info("web: %s (%s) logged in from %s", user, s.role, address)
        raise resp

    async def logout(request: web.Request):
        s = face.sessions.get(request.cookies.get(SESSION_COOKIE))
        if s is None:
            raise web.HTTPSeeOther("/login")
        form = await request.post()
        token = request.headers.get("X-CSRF-Token") or form.get("csrf")
        if not same_token(token, s.csrf):
            return _json(403, {"ok": False, "message": "CSRF token missing or wrong"})
        face.sessions.end(s.id)
        resp = web.HTTPSeeOther("/login")
        resp.del_cookie(SESSION_COOKIE, path="/")
        log.info("web: %s logged out", s.user)
        raise resp

    async def static(request: web.Request):
        name = request.match_info["name"]
        found = None if name.endswith(".html") else face.static(name)   # pages: / and /login
        if found is None:
            raise web.HTTPNotFound()
        body, ctype = found
        return web.Response(body=body, content_type=ctype)

    # -- reads -----------------------------------------------------------------------------
    def reader(request: web.Request) -> Session:
        s = session_of(request)
        if s is None:
            raise web.HTTPUnauthorized(text='{"ok":false,"message":"log in first"}',
                                       content_type="application/json")
        return s

    async def session_info(request: web.Request):
        s = reader(request)
        return _json(200, {"user": s.user, "role": s.role, "csrf": s.csrf,
                           "may": sorted(MAY.get(s.role, ())), "loops": face.facts(),
                           "update_interval": face.update_interval,
                           "trend_minutes": face.trend_minutes,
                           "write_timeout": face.write_timeout})

    async def status(request: web.Request):
        reader(request)
        if face.broadcast.document is None:
            return _json(503, {"ok": False, "message": "no snapshot from the scan yet"})
        return _json(200, face.broadcast.document)

    async def trend(request: web.Request):
        reader(request)
        name = request.match_info["loop"]
        try:
            since = float(request.query.get("since", 0))
            return _json(200, face.trends.series(name, since))
        except KeyError:
            return _json(404, {"ok": False, "message": f"no loop {name!r}"})
        except ValueError:
            return _json(400, {"ok": False, "message": "since must be a number (s)"})

    async def events(request: web.Request):
        reader(request)
        if len(face.streams) >= face.max_streams:
            return _json(503, {"ok": False, "message": f"{face.max_streams} live streams "
                               "served already"})
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream",
                                           "Cache-Control": "no-store",
                                           "X-Accel-Buffering": "no"})
        await resp.prepare(request)
        task = asyncio.current_task()
        face.streams.add(task)
        try:
            seen = 0
            await resp.write(b"retry: 2000\n\n")
            while True:
                seen, event = await face.broadcast.after(seen)
                await resp.write(event)
                await asyncio.sleep(face.update_interval)
        except ConnectionResetError:            # the browser went away
            pass
        finally:
            face.streams.discard(task)
        return resp

    async def metrics(request: web.Request):
        face.metrics.gauges = {
            "smcrt_web_sessions": ("Logged-in web sessions", len(face.sessions)),
            "smcrt_web_streams": ("Live-update streams open", len(face.streams))}
        return web.Response(body=face.metrics.render(),
                            headers={"Content-Type": "text/plain; version=0.0.4; charset=utf-8"})

    async def healthz(request: web.Request):
        code, body = face.health()
        return _json(code, body)

    # -- writes ----------------------------------------------------------------------------
    def writer(request: web.Request) -> Session | web.Response:
        """The session of a POST, or the answer refusing it (no login, no CSRF token)."""
        s = face.sessions.get(request.cookies.get(SESSION_COOKIE))
        if s is None:
            return _json(401 if not face.allow_anonymous else 403,
                         {"ok": False, "message": "log in to write (anonymous visitors read "
                          "only)"})
        if not same_token(request.headers.get("X-CSRF-Token"), s.csrf):
            log.warning("web: %s: POST %s without a valid CSRF token refused", s.user,
                        request.path)
            return _json(403, {"ok": False, "message": "CSRF token missing or wrong"})
        return s

    async def json_body(request: web.Request, key: str, what: str):
        """``body[key]`` of a JSON object body, or the 400 answer refusing the body."""
        try:
            body = json.loads(await request.text())
            if not isinstance(body, dict) or key not in body:
                raise ValueError(f"expected {{\"{key}\": {what}}}")
        except ValueError as exc:
            return _json(400, {"ok": False, "message": f"not a JSON command: {exc}"})
        return body[key]

    async def command(request: web.Request):
        s = writer(request)
        if not isinstance(s, Session):
            return s
        loop, action = request.match_info["loop"], request.match_info["action"]
        if loop not in face.loops:
            return _json(404, {"ok": False, "message": f"no loop {loop!r}"})
        if action not in ACTIONS:
            return _json(404, {"ok": False, "message": f"unknown action {action!r}; one of "
                               f"{', '.join(ACTIONS)}"})
        if not s.may(action):
            return _json(403, {"ok": False, "message": f"{s.user} ({s.role}) may not "
                               f"{action}"})
        value = await json_body(request, "value", "...")
        if isinstance(value, web.Response):
            return value
        code, out = await face.write(s.user, loop, action, value)
        return _json(code, out)

    # -- proposals (engineers) ----------------------------------------------------------------
    def engineer(request: web.Request, s: Session) -> web.Response | None:
        """The refusal of a proposal request: an unknown loop, a role that may not apply."""
        if request.match_info["loop"] not in face.loops:
            return _json(404, {"ok": False, "message": f"no loop {request.match_info['loop']!r}"})
        if not s.may("apply"):
            return _json(403, {"ok": False, "message": f"{s.user} ({s.role}) may not review or "
                               "apply proposals"})
        return None

    async def proposal_list(request: web.Request):
        s = reader(request)
        refused = engineer(request, s)
        return refused or _json(*await proposals.listing(face, request.match_info["loop"]))

    async def proposal_review(request: web.Request):
        s = reader(request)
        refused = engineer(request, s)
        return refused or _json(*await proposals.review(
            face, s.user, request.match_info["loop"], request.query.get("name")))

    async def proposal_apply(request: web.Request):
        s = writer(request)
        if not isinstance(s, Session):
            return s
        refused = engineer(request, s)
        if refused:
            return refused
        name = await json_body(request, "name", "FILE")
        if isinstance(name, web.Response):
            return name
        return _json(*await proposals.apply(face, s.user, request.match_info["loop"], name))

    app = web.Application(middlewares=[headers], client_max_size=MAX_BODY)
    app.router.add_get("/", index)
    app.router.add_get("/login", login_form)
    app.router.add_post("/login", login)
    app.router.add_post("/logout", logout)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/api/session", session_info)
    app.router.add_get("/api/status", status)
    app.router.add_get("/api/trend/{loop}", trend)
    app.router.add_get("/events", events)
    app.router.add_post("/api/loops/{loop}/{action}", command)
    app.router.add_get("/api/loops/{loop}/proposals", proposal_list)
    app.router.add_get("/api/loops/{loop}/proposals/review", proposal_review)
    app.router.add_post("/api/loops/{loop}/proposals/apply", proposal_apply)
    app.router.add_get("/metrics", metrics)
    app.router.add_get("/healthz", healthz)
    return app
