# A complete MF-RL-falsify deployment: a Zenoh router, one container per simulator
# fidelity, and the learner daemon, all talking through the router.
#
#   docker compose -p mfrl-falsify -f docker/compose.yaml up --build --abort-on-container-exit learner
#
# The result lands in ./results/ on the host. Swap `sim-high` for your own high-fidelity
# simulator service (any language; see protocol/PROTOCOL.md): nothing else changes.
x-mfrl: &mfrl
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: mfrl-falsify:latest
  depends_on:
    - router
  restart: on-failure

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "127.0.0.1:7447:7447"   # reach it from the host only

  sim-low:
    <<: *mfrl
    command: ["mfrl-sim", "serve", "gridworld", "--fidelity", "low", "--instance", "docker-low",
              "--mode", "client", "--connect", "tcp/router:7447"]

  sim-high:
    <<: *mfrl
    command: ["mfrl-sim", "serve", "gridworld", "--fidelity", "high", "--instance", "docker-high",
              "--mode", "client", "--connect", "tcp/router:7447"]

  learner:
    <<: *mfrl
    restart: "no"
    depends_on:
      - router
      - sim-low
      - sim-high
    command: ["mfrl-learner", "run", "examples/gridworld-mf-remote.toml", "--quiet",
              "--mode", "client", "--connect", "tcp/router:7447",
              "--wait-for-simulators", "60", "--json", "/results/gridworld-mf-remote.json"]
    volumes:
      - ../results:/results
