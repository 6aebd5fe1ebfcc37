"""``gazed run``: the daemon, its resources and pipeline at the top, and its three rooms,
session, bus and web (docs/architecture.md, "Inside the service")."""
