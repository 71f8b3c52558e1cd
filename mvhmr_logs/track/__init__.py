"""People across views and over time: cross-view association, the trackers (one interface,
``track/base.py``; ``make_tracker`` picks one), identity stitching across chunks and workers."""
