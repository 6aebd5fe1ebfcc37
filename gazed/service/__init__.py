"""`gazed run`: the daemon (frame pipeline, session manager, control), live sessions, events,
the tablet page server and the systemd notifications.
"""
