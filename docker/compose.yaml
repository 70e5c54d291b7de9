# A complete MF-RL-falsify deployment: a Zenoh router, one container per simulator
# fidelity (the high fidelity scaled to two instances: the learner spreads its calls over
# both), and the learner, all talking through the router.
#
#   docker compose -p mfrl-falsify -f docker/compose.yaml up --build --abort-on-container-exit learner
#   (docker-compose 1.x ignores deploy.replicas: add --scale sim-high=2)
#
# The result lands in ./results/ on the host (MFRL_RESULTS overrides; the container user has
# uid 1000 and must be able to write there). Swap `sim-high` for your own high-fidelity
# simulator service (any language; see protocol/PROTOCOL.md): nothing else changes.
# Without access to the eclipse/zenoh image, add -f docker/compose.router-local.yaml.
#
# Every session authenticates with one secret file (docs/security.md): make it first, readable
# by the containers' user (uid 1000) only, e.g.
#   mfrl-sim secret docker/secret && chown 1000 docker/secret     (MFRL_SECRET: another path)
# The router checks every connection against it; nothing without it can join.
x-mfrl: &mfrl
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: ${MFRL_IMAGE:-mfrl-falsify:latest}
  depends_on:
    - router
  restart: on-failure
  environment:
    MFRL_SECRET_FILE: /run/mfrl/secret
  volumes:
    - ${MFRL_SECRET:-./secret}:/run/mfrl/secret:ro

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh-router.json5:/etc/zenoh/router.json5:ro
      - ${MFRL_SECRET:-./secret}:/run/mfrl/secret:ro
    environment:
      MFRL_SECRET_FILE: /run/mfrl/secret   # (for the local router of compose.router-local.yaml)
    ports:
      - "127.0.0.1:${MFRL_ROUTER_PORT:-7447}:7447"   # reach it from the host only

  sim-low:
    <<: *mfrl
    command: ["mfrl-sim", "serve", "gridworld", "--fidelity", "low", "--instance", "docker-low",
              "--mode", "client", "--connect", "tcp/router:7447"]

  sim-high:   # every replica is its own instance (the default instance id is HOST-PID)
    <<: *mfrl
    deploy:
      replicas: 2
    command: ["mfrl-sim", "serve", "gridworld", "--fidelity", "high",
              "--mode", "client", "--connect", "tcp/router:7447"]

  learner:
    <<: *mfrl
    restart: "no"
    depends_on:
      - router
      - sim-low
      - sim-high
    command: ["mfrl-learner", "run", "examples/gridworld-mf-remote.toml", "--quiet", "--workers", "2",
              "--mode", "client", "--connect", "tcp/router:7447",
              "--wait-for-simulators", "60", "--json", "/results/gridworld-mf-remote.json"]
    volumes:
      - ${MFRL_SECRET:-./secret}:/run/mfrl/secret:ro
      - ${MFRL_RESULTS:-../results}:/results
