"""mfrl.services: the built-in simulators, plug-in loading, and (over Zenoh) the services."""
