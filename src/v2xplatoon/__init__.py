"""v2xplatoon."""
