"""Recorded runs: reading MCAP bags, evaluating and replaying them."""
