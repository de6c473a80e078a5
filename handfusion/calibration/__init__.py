"""Self-calibration from confident camera frames: hand shape (and, in their rooms, glove and IMUs)."""
