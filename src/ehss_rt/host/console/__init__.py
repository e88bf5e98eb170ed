"""`ehss-host console`: the operator's web page for one axis (the `console` extra).

    link.py      host-link client: telemetry window, status, reconnect, claim, recording
    decimate.py  min/max per pixel column
    gains.py     a controller's gains form (schema with bounds, current values)
    guard.py     loopback/Host check, token, WebSocket Origin check
    app.py       Starlette routes and the page's WebSocket
    server.py    binding, the token, uvicorn
    static/      the page (plain HTML/JS) and uPlot, vendored (MIT): no internet needed
"""
