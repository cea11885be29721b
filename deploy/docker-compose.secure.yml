# A bearer token for every service, from a Docker secret (a file; nothing in the environment):
#
#   openssl rand -hex 32 > deploy/token      # or any token file; MAXENT_TOKEN_FILE=PATH
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up -d
#   MAXENT_AUTH_TOKEN_FILE=deploy/token maxent act --addr http://127.0.0.1:7071 --obs 1,0,0
#
# Each maxent process reads the file named by MAXENT_AUTH_TOKEN_FILE at start: the servers
# (replay, learner, reward learner) then require the token on every call but Info, health and
# reflection (so the health checks need none), and the clients (actors, the learner's replay
# and reward connections, remote envs) send it. The env host (profile gym) requires it on
# every call but health's; its token must have at least 32 characters.
x-token: &token
  secrets: [maxent_token]
  environment:
    MAXENT_AUTH_TOKEN_FILE: /run/secrets/maxent_token

services:
  replay: *token
  learner: *token
  actor: *token
  reward: *token
  envhost: *token

secrets:
  maxent_token:
    file: ${MAXENT_TOKEN_FILE:-./token}
