"""palpate.actuators."""
