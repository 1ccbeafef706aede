"""palpate.configs."""
