"""``facecap label``: browser pages to set up a capture and review its tracks (issue 11).

:mod:`.http` is the small standard-library server both pages run on (the app protocol is in its
docstring); :mod:`.setup_app` is the set-up page's JSON API; the pages themselves are plain
HTML/JS/CSS in ``static/`` (``common.js`` holds the shared zoomable frame viewer).
"""
