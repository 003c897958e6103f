"""Start-up checks that find what would make a capture day fail before the service reports ready."""
