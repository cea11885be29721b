# The maxent cluster on one host: replay, learner and actors as containers talking gRPC.
#
#   deploy/build-image.sh                      # or: docker build -f deploy/Dockerfile -t maxent:latest .
#   docker compose -f deploy/docker-compose.yml up -d --scale actor=4
#   maxent act --addr http://127.0.0.1:7071 --obs 1.0,0.0,0.0 --deterministic
#   docker compose -f deploy/docker-compose.yml down          # add -v to drop the volumes
#
# (`docker-compose` on machines with Compose v1.) Configuration through environment variables
# (or an .env file next to this one): MAXENT_IMAGE, MAXENT_ENV (Gymnasium id; its embedded TOML
# preset sizes the networks and the rate limiter), MAXENT_UPDATES, MAXENT_SEED, MAXENT_EXPLORE,
# MAXENT_POLICY_PORT and MAXENT_REPLAY_PORT (the learner's PolicyService and the replay service on
# the host, loopback only), MAXENT_MIN_FREE_MB (replay's free-space reserve, default 256), RUST_LOG.
# Health checks go through the standard gRPC health service (`maxent health`).
#
# A bearer token on every service, from a Docker secret file (deploy/docker-compose.secure.yml):
#
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up -d
#
# TLS between the containers (deploy/docker-compose.tls.yml; MAXENT_SCHEME=https switches the
# URLs and health checks to https://):
#
#   MAXENT_SCHEME=https docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.tls.yml up -d
#
# Inverse RL (profile `irl`): a reward learner joins, trained on expert demos from the host
# directory MAXENT_DEMOS_DIR (default deploy/demos) file MAXENT_DEMOS_FILE; the learner trains
# on its reward and actors insert reward 0. deploy/irl.env sets the variables that switch the
# other services over:
#
#   docker compose -f deploy/docker-compose.yml --env-file deploy/irl.env --profile irl up -d
#
# Environments from Gymnasium (profile `gym`): an env host container (deploy/Dockerfile.envhost,
# Python with gymnasium and mujoco) serves the envs over maxent.v1.EnvService, and replay, the
# learner (its evaluations) and every actor reach it by URL:
#
#   docker build -f deploy/Dockerfile.envhost -t maxent-envhost:latest .
#   MAXENT_ENV=grpc://envhost:50061/HalfCheetah-v5 MAXENT_UPDATES=990000 \
#     docker compose -f deploy/docker-compose.yml --profile gym up -d --scale actor=2
#
# (The learner picks the preset by the id inside the URL.) Services that start before the host
# serves wait for it (up to MAXENT_ENV_TIMEOUT, default 30 s). deploy/check-envhost.sh builds the
# env-host image without a registry and runs this profile.

x-maxent: &maxent
  image: ${MAXENT_IMAGE:-maxent:latest}
  restart: unless-stopped
  environment:
    RUST_LOG: ${RUST_LOG:-info}
    # Inverse RL (deploy/irl.env): the learner's reward source, actors hide the env's reward.
    MAXENT_REWARD: ${MAXENT_REWARD:-}
    MAXENT_HIDE_REWARD: ${MAXENT_HIDE_REWARD:-false}
  init: true

services:
  replay:
    <<: *maxent
    command:
      - replay
      - --listen=0.0.0.0:50051
      # Compose's private network without a token unless docker-compose.secure.yml gives one
      # (then --insecure has no effect): servers refuse 0.0.0.0 without a token otherwise.
      - --insecure
      - --env=${MAXENT_ENV:-Pendulum-v1}
      - --data-dir=/data/replay
      # One update (256 samples) per env step once 100 transitions are in, as `maxent up`
      # (irl.env adds the reward learner's 64: 256 samples per 4 env steps).
      - --min-size=100
      - --samples-per-insert=${MAXENT_SAMPLES_PER_INSERT:-256}
      - --snapshot-every=30
      - --metrics-listen=0.0.0.0:9100
      # Below this much free space on the data volume inserts get RESOURCE_EXHAUSTED (actors
      # pause and retry; sampling goes on) until space returns.
      - --min-free-mb=${MAXENT_MIN_FREE_MB:-256}
    volumes:
      - replay-data:/data
    ports:
      # For `maxent status` and clients on the host (loopback only).
      - "127.0.0.1:${MAXENT_REPLAY_PORT:-50051}:50051"
    healthcheck:
      test: ["CMD", "/usr/local/bin/maxent", "health", "--addr", "${MAXENT_SCHEME:-http}://127.0.0.1:50051"]
      interval: 2s
      timeout: 2s
      retries: 30

  learner:
    <<: *maxent
    command:
      - learner
      - --replay=${MAXENT_SCHEME:-http}://replay:50051
      - --listen=0.0.0.0:7071
      # Compose's private network without a token unless docker-compose.secure.yml gives one
      # (then --insecure has no effect): servers refuse 0.0.0.0 without a token otherwise.
      - --insecure
      - --env=${MAXENT_ENV:-Pendulum-v1}
      - --updates=${MAXENT_UPDATES:-19900}
      - --seed=${MAXENT_SEED:-0}
      - --out=/data/learner
      - --metrics-listen=0.0.0.0:9100
      # When training is done, go on serving the final policy.
      - --keep-serving
    volumes:
      - learner-data:/data
    ports:
      - "127.0.0.1:${MAXENT_POLICY_PORT:-7071}:7071"
    depends_on:
      replay:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/maxent", "health", "--addr", "${MAXENT_SCHEME:-http}://127.0.0.1:7071"]
      interval: 2s
      timeout: 2s
      retries: 30

  actor:
    <<: *maxent
    command:
      - actor
      - --replay=${MAXENT_SCHEME:-http}://replay:50051
      - --weights=${MAXENT_SCHEME:-http}://learner:7071
      - --env=${MAXENT_ENV:-Pendulum-v1}
      # Each replica's id comes from its container's host name.
      - --actor-id=auto
      # A restarted container gets the same arguments: the clock tells its starts apart.
      - --incarnation=auto
      - --seed=${MAXENT_SEED:-0}
      - --explore=${MAXENT_EXPLORE:-policy}
      - --ship-every=1
      - --metrics-listen=0.0.0.0:9100
    depends_on:
      replay:
        condition: service_healthy

  reward:
    <<: *maxent
    profiles: ["irl"]
    command:
      - reward
      - --demos=/demos/${MAXENT_DEMOS_FILE:-demos.safetensors}
      - --replay=${MAXENT_SCHEME:-http}://replay:50051
      - --listen=0.0.0.0:7072
      # Compose's private network without a token unless docker-compose.secure.yml gives one
      # (then --insecure has no effect): servers refuse 0.0.0.0 without a token otherwise.
      - --insecure
      # AIRL's structured discriminator f − log π needs the learner's policy.
      - --policy=${MAXENT_SCHEME:-http}://learner:7071
      - --seed=${MAXENT_SEED:-0}
      - --out=/data/reward
      - --metrics-listen=0.0.0.0:9100
    volumes:
      - reward-data:/data
      - ${MAXENT_DEMOS_DIR:-./demos}:/demos:ro
    depends_on:
      replay:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/maxent", "health", "--addr", "${MAXENT_SCHEME:-http}://127.0.0.1:7072"]
      interval: 2s
      timeout: 2s
      retries: 30

  envhost:
    profiles: ["gym"]
    image: ${MAXENT_ENVHOST_IMAGE:-maxent-envhost:latest}
    restart: unless-stopped
    init: true
    # Inside compose's private network, without a token unless docker-compose.secure.yml
    # gives one (then --insecure has no effect): the host refuses 0.0.0.0 otherwise.
    command: ["--listen", "0.0.0.0:50061", "--insecure"]
    healthcheck:
      test: ["CMD", "python", "-c", "import grpc, sys; from grpc_health.v1 import health_pb2 as h, health_pb2_grpc as g; s = g.HealthStub(grpc.insecure_channel('127.0.0.1:50061')).Check(h.HealthCheckRequest(), timeout=2); sys.exit(0 if s.status == h.HealthCheckResponse.SERVING else 1)"]
      interval: 2s
      timeout: 3s
      retries: 30

volumes:
  replay-data:
  learner-data:
  reward-data:
