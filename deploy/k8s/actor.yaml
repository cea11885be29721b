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
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      terminationGracePeriodSeconds: 15
      containers:
        - name: actor
          image: maxent:0.1.0
          imagePullPolicy: IfNotPresent
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
            readOnlyRootFilesystem: true
          env:
            # Clients send it, servers without --auth-token-file require it (secret.yaml).
            - name: MAXENT_AUTH_TOKEN
              valueFrom: {secretKeyRef: {name: maxent-auth, key: token}}
          args:
            - actor
            - --replay=http://replay:50051
            - --weights=http://learner:7071
            - --env=Pendulum-v1
            - --actor-id=auto
            # A restarted container gets the same arguments: the clock tells its starts apart.
            - --incarnation=auto
            - --ship-every=1
            - --metrics-listen=0.0.0.0:9100
          ports:
            - {name: metrics, containerPort: 9100}
          # An actor serves no gRPC; its metrics endpoint answers while its loop runs.
          readinessProbe:
            httpGet: {path: /metrics, port: 9100}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /metrics, port: 9100}
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: 250m, memory: 256Mi}
            limits: {cpu: "1", memory: 512Mi}
          volumeMounts:
            # The root file system is read-only; scratch space, if anything wants it.
            - {name: tmp, mountPath: /tmp}
      volumes:
        - {name: tmp, emptyDir: {sizeLimit: 64Mi}}
