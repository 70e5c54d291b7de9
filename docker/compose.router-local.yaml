# Where the eclipse/zenoh image cannot be pulled: the router is the project's own
# `mfrl-sim router` (a Python Zenoh session in router mode), from the project image.
#   docker compose -f docker/compose.yaml -f docker/compose.router-local.yaml up ...
services:
  router:
    image: ${MFRL_IMAGE:-mfrl-falsify:latest}
    command: ["mfrl-sim", "router", "--listen", "tcp/0.0.0.0:7447"]
