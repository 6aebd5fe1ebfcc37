"""Pluggable robots: each adapter gives frames with capture times, shows pages and speaks.

The adapters (pepper over NAOqi, webcam, file, and a NAOqi-speaking mock robot) are built in
their own issue; this package holds them, imported lazily by name from the configuration.
"""
