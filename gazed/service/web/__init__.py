"""The web room: the tablet's page server and who may connect to it, the experimenter's
console with its view and preview, and the static files both serve (docs/console.md)."""
