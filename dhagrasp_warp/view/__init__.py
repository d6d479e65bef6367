"""Browser viewer of grasp datasets (Viser): ``python -m dhagrasp_warp.view DATASET``; see docs/view.md.

:mod:`.scene` reads what to draw from a dataset folder (no web server); :mod:`.app` is the page.
"""
