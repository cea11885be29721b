# The bearer token every maxent server requires and every client sends (as MAXENT_AUTH_TOKEN in
# each pod). Replace the placeholder before the first apply, for example:
#
#   kubectl create secret generic maxent-auth --from-literal=token="$(openssl rand -hex 32)" \
#     --dry-run=client -o yaml > deploy/k8s/secret.yaml
#
# Health checks, reflection and the Info calls stay open, so probes need no token.
apiVersion: v1
kind: Secret
metadata:
  name: maxent-auth
  labels: {app.kubernetes.io/name: maxent}
type: Opaque
stringData:
  token: replace-me-with-a-random-token
