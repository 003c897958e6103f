"""The operator's dashboard: a status snapshot rendered for the terminal."""
