"""The capture service: config, pipeline threads, recorder, status and the daemon that runs them."""
