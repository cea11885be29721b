apiVersion: apps/v1
kind: Deployment
metadata:
  name: actor
spec:
  template:
    spec:
      containers:
        - name: actor
          args:
            - actor
            - --replay=http://replay:50051
            - --weights=http://learner:7071
            - --env=grpc://127.0.0.1:50061/HalfCheetah-v5
            - --actor-id=auto
            - --ship-every=1
            - --metrics-listen=0.0.0.0:9100
        - name: envhost
          image: maxent-envhost:0.1.0
          imagePullPolicy: IfNotPresent
          args: ["--listen", "127.0.0.1:50061"]
          securityContext:
            allowPrivilegeEscalation: false
            capabilities: {drop: ["ALL"]}
          resources:
            requests: {cpu: 500m, memory: 512Mi}
            limits: {memory: 2Gi}
