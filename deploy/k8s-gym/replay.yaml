apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: replay
spec:
  template:
    spec:
      containers:
        - name: replay
          args:
            - replay
            - --listen=0.0.0.0:50051
            - --obs-dim=17
            - --act-dim=6
            - --data-dir=/data/replay
            - --min-size=10000
            - --samples-per-insert=256
            - --snapshot-every=30
            - --metrics-listen=0.0.0.0:9100
