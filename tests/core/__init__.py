"""The pure core (gazed.core), its oracle and its golden traces."""
