# Actors: a Deployment that scales (`kubectl scale deployment/actor --replicas=N`). Each pod's
# actor id comes from its host name; transitions go to replay over gRPC, weights come from the
# learner's PolicyService stream.
apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: actor}
spec:
  replicas: 4
  selector:
    matchLabels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: actor}
  template:
    metadata:
      labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: actor}
    spec:
      securityContext: {runAsUser: 10001, runAsGroup: 10001, runAsNonRoot: true}
      terminationGracePeriodSeconds: 15
      containers:
        - name: actor
          image: maxent:latest
          imagePullPolicy: IfNotPresent
          args:
            - actor
            - --replay=http://replay:50051
            - --weights=http://learner:7071
            - --env=Pendulum-v1
            - --actor-id=auto
            - --ship-every=1
            - --metrics-listen=0.0.0.0:9100
          ports:
            - {name: metrics, containerPort: 9100}
          resources:
            requests: {cpu: 250m, memory: 256Mi}
