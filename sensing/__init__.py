"""palpate.sensing."""
