"""The robot adapters (robot_adapters)."""
