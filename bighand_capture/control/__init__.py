"""The control socket: the JSON-lines protocol the CLI and operators use to drive the service."""
