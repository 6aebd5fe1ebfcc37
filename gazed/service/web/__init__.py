"""The web room: the tablet's page server with its client gate and its page, and the
experimenter's console with its view, preview and static files (docs/console.md)."""
