# The cluster on a Gymnasium env (here HalfCheetah-v5, MuJoCo): an env host sidecar
# (deploy/Dockerfile.envhost) next to each actor and next to the learner (its evaluations), each
# reached on the pod's loopback as grpc://127.0.0.1:50061/ID; replay is sized by the env's
# dimensions instead of opening it. For another env, change the id and the two dimensions.
#
#   docker build -f deploy/Dockerfile.envhost -t maxent-envhost:0.1.0 .
#   kubectl apply -k deploy/k8s-gym
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
resources:
  - ../k8s
patches:
  - path: replay.yaml
  - path: learner.yaml
  - path: actor.yaml
