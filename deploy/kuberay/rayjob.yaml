# One training run as a Kubernetes job: KubeRay starts a cluster, runs the entrypoint on it,
# and tears the cluster down when the run ends.
#   kubectl apply -f deploy/kuberay/rayjob.yaml
#   kubectl logs -f job/uav-swarm-paper-maddpg
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: uav-swarm-paper-maddpg
spec:
  entrypoint: swarm train --preset paper-maddpg --workers 4 --out /home/ray/runs/paper-maddpg
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        dashboard-host: "0.0.0.0"
      template:
        spec:
          containers:
            - name: ray-head
              image: uav-swarm:0.1.0
              resources:
                requests: {cpu: "4", memory: 16Gi}
                limits: {cpu: "4", memory: 16Gi}
    workerGroupSpecs:
      - groupName: rollout
        replicas: 2
        minReplicas: 1
        maxReplicas: 8
        rayStartParams: {}
        template:
          spec:
            containers:
              - name: ray-worker
                image: uav-swarm:0.1.0
                resources:
                  requests: {cpu: "4", memory: 8Gi}
                  limits: {cpu: "4", memory: 8Gi}
