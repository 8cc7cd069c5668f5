"""``stembot view``: the robot's keys, live or from a recording, in Rerun.

``scene`` turns one bus payload into the Rerun entities it shows (pure: no Zenoh, no Rerun, so
the mapping is tested with plain arrays); ``sink`` is the only module that imports ``rerun``;
``drivers`` feeds the scene from an MCAP recording or from a live session. ``cli/view.py`` is
the command line. See ``docs/viewer.md``.
"""
