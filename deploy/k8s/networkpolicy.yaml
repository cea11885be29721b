# Only actors and the learner may reach replay's gRPC port; its metrics port stays open to the
# namespace's scrapers. (Enforced where the cluster's network plugin implements NetworkPolicy.)
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: replay-ingress
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
spec:
  podSelector:
    matchLabels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchExpressions:
              - {key: app.kubernetes.io/name, operator: In, values: [maxent]}
              - {key: app.kubernetes.io/component, operator: In, values: [actor, learner]}
      ports:
        - {protocol: TCP, port: 50051}
    - ports:
        - {protocol: TCP, port: 9100}
