"""mfrl.services: simulators (grid world, Gymnasium adapter, plug-in loader), conformance, ``mfrl-sim``."""
