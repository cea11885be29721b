apiVersion: apps/v1
kind: Deployment
metadata:
  name: learner
spec:
  template:
    spec:
      containers:
        - name: learner
          args:
            - learner
            - --replay=http://replay:50051
            - --listen=0.0.0.0:7071
            - --env=grpc://127.0.0.1:50061/HalfCheetah-v5
            - --updates=990000
            - --out=/data/learner
            - --metrics-listen=0.0.0.0:9100
            - --keep-serving
        - name: envhost
          image: maxent-envhost:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["--listen", "127.0.0.1:50061"]
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
          resources:
            requests: {cpu: 250m, memory: 512Mi}
            limits: {memory: 2Gi}
