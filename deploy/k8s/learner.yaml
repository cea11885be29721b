# The learner: one replica (a Deployment with the Recreate strategy, so two never train at once)
# with its checkpoints on a persistent volume, so a restarted pod resumes; its PolicyService
# (weights for actors, the policy for clients) is the `learner` Service on port 7071.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: learner-data
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
spec:
  accessModes: [ReadWriteOnce]
  resources:
    requests: {storage: 1Gi}
---
apiVersion: v1
kind: Service
metadata:
  name: learner
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
spec:
  selector: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
  ports:
    - {name: grpc, port: 7071, targetPort: 7071}
    - {name: metrics, port: 9100, targetPort: 9100}
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
  labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
spec:
  replicas: 1
  strategy: {type: Recreate}
  selector:
    matchLabels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
  template:
    metadata:
      labels: {app.kubernetes.io/name: maxent, app.kubernetes.io/component: learner}
    spec:
      securityContext:
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        runAsNonRoot: true
        seccompProfile: {type: RuntimeDefault}
      containers:
        - name: learner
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
            - learner
            - --replay=http://replay:50051
            - --listen=0.0.0.0:7071
            - --env=Pendulum-v1
            - --updates=19900
            - --out=/data/learner
            - --metrics-listen=0.0.0.0:9100
            - --keep-serving
          ports:
            - {name: grpc, containerPort: 7071}
            - {name: metrics, containerPort: 9100}
          readinessProbe:
            grpc: {port: 7071}
            periodSeconds: 5
          livenessProbe:
            grpc: {port: 7071}
            periodSeconds: 10
            failureThreshold: 6
          resources:
            requests: {cpu: "1", memory: 1Gi}
            limits: {cpu: "2", memory: 2Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
            # The root file system is read-only; scratch space, if anything wants it.
            - {name: tmp, mountPath: /tmp}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: learner-data}
        - {name: tmp, emptyDir: {sizeLimit: 64Mi}}
