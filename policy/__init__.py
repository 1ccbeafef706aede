"""palpate.policy."""
