"""The live map in the browser: an aiohttp server with WebSocket updates and a Leaflet
page shipped in static/ (no CDN).  ``fly``/``demo --web`` show a flight live,
``mavsearch view DIR`` replays a finished run with a time slider.
"""
