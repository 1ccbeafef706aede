"""palpate.perception."""
