"""The live web page of a flight and the replay of a finished one (``--web``, ``utm-gcs replay``).

:mod:`utm_gcs.web.state` builds what the page shows (no network I/O); :mod:`utm_gcs.web.server` serves it
with aiohttp (imported only when a page is served). The JavaScript and CSS are in ``static/``,
Leaflet vendored from the npm registry with its licence: the page needs no internet.
"""

from utm_gcs.web.state import LiveSource, ReplaySource, write_replay

__all__ = ["LiveSource", "ReplaySource", "write_replay"]
