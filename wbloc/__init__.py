"""wbloc."""
