"""The remote lab: the twin and the rig served to browsers (``pendulum-twin serve``).

:mod:`.protocol` (the JSON-LD state message, the commands, the rate bound; no web
framework), :mod:`.station` (a rig as served: a virtual rig per visitor, or the real rig
at the gateway, driven through the one closed loop), :mod:`.app` (the Starlette app: the
page, the instructor's list, the websocket, who may drive); ``static/`` the page itself
(one HTML file, no build step).  See docs/remote-lab.md.
"""
