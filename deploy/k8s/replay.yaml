# The replay service: a StatefulSet (one replica) whose write-ahead log and snapshots live on a
# persistent volume, so a rescheduled pod restores what it had. Actors and the learner reach it
# at replay:50051 (gRPC).
apiVersion: v1
kind: Service
metadata:
  name: replay
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
spec:
  selector: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
  ports:
    - {name: grpc, port: 50051, targetPort: 50051}
    - {name: metrics, port: 9100, targetPort: 9100}
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
spec:
  serviceName: replay
  replicas: 1
  selector:
    matchLabels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
  template:
    metadata:
      labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: replay}
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      terminationGracePeriodSeconds: 30
      containers:
        - name: replay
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
            - replay
            - --listen=0.0.0.0:50051
            - --env=Pendulum-v1
            - --data-dir=/data/replay
            - --min-size=100
            - --samples-per-insert=256
            - --snapshot-every=30
            - --metrics-listen=0.0.0.0:9100
          ports:
            - {name: grpc, containerPort: 50051}
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            grpc: {port: 50051}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 50051}
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: 500m, memory: 1Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
            # The root file system is read-only; scratch space, if anything wants it.
            - {name: tmp, mountPath: /tmp}
      volumes:
        - {name: tmp, emptyDir: {sizeLimit: 64Mi}}
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests: {storage: 10Gi}
