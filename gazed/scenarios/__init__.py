"""The scenarios that ship with gazed (their files live in configs/scenarios/)."""
