# TLS between the containers: every server (replay, learner, reward learner) serves its gRPC
# port over TLS with the certificate and key given as Docker secrets, and every client trusts
# the CA given the same way. Set MAXENT_SCHEME=https so the URLs and health checks use it:
#
#   MAXENT_TLS_CERT_FILE=cert.pem MAXENT_TLS_KEY_FILE=key.pem MAXENT_TLS_CA_FILE=ca.pem \
#   MAXENT_SCHEME=https docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.tls.yml up -d
#   MAXENT_TLS_CA=ca.pem maxent act --addr https://127.0.0.1:7071 --obs 1,0,0
#
# The certificate must name the services (replay, learner, reward) and 127.0.0.1 (the health
# checks) as subject alternative names; a self-signed one can be its own CA. The key file is
# bind-mounted with the host file's permissions: readable by uid 10001 (the image's user) and
# by nobody else you do not trust. Combine with docker-compose.secure.yml for a token as well.
# (deploy/irl.env names the reward stream over http://; with TLS set MAXENT_REWARD to
# https://reward:7072.)
x-tls: &tls
  secrets: [maxent_tls_cert, maxent_tls_key, maxent_tls_ca]
  environment:
    MAXENT_TLS_CERT: /run/secrets/maxent_tls_cert
    MAXENT_TLS_KEY: /run/secrets/maxent_tls_key
    MAXENT_TLS_CA: /run/secrets/maxent_tls_ca

services:
  replay: *tls
  learner: *tls
  actor: *tls
  reward: *tls

secrets:
  maxent_tls_cert:
    file: ${MAXENT_TLS_CERT_FILE:-./tls/cert.pem}
  maxent_tls_key:
    file: ${MAXENT_TLS_KEY_FILE:-./tls/key.pem}
  maxent_tls_ca:
    file: ${MAXENT_TLS_CA_FILE:-./tls/ca.pem}
