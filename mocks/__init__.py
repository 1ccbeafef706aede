"""palpate.mocks."""
