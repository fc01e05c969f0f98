"""The web faceplate (interface kind ``web``): operators watch and run the loops from a
browser. Served by the interface process (never the scan's), with aiohttp, the optional
extra ``web``.

* :mod:`runtime.web.app`: the kind (:class:`~runtime.web.app.WebFaceplate`, its schema) and
  its life cycle on the interface thread's event loop; writes on the command path;
* :mod:`runtime.web.routes`: the aiohttp application (pages, API, live events, login);
* :mod:`runtime.web.auth`: roles, sessions, CSRF tokens;
* :mod:`runtime.web.live`: the overview document, trend rings, server-sent events;
* :mod:`runtime.web.metrics`: ``GET /metrics`` (prometheus_client);
* ``static/``: the page's HTML, JavaScript and CSS (package data; no CDN, no chart library).
"""
