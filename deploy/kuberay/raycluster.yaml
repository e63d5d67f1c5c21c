# A long-lived Ray cluster on Kubernetes (KubeRay operator >= 1.1):
#   kubectl apply -f deploy/kuberay/raycluster.yaml
#   kubectl port-forward svc/uav-swarm-head-svc 8265:8265
#   ray job submit --address http://localhost:8265 -- \
#       swarm train --preset masac-vs-maddpg --out /home/ray/runs/masac-vs-maddpg
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: uav-swarm
spec:
  rayVersion: "2.61.0"
  enableInTreeAutoscaling: true
  headGroupSpec:
    rayStartParams:
      dashboard-host: "0.0.0.0"
    template:
      spec:
        containers:
          - name: ray-head
            image: uav-swarm:0.1.0
            ports:
              - containerPort: 6379
                name: gcs
              - containerPort: 8265
                name: dashboard
              - containerPort: 10001
                name: client
            resources:
              requests: {cpu: "4", memory: 16Gi}
              limits: {cpu: "4", memory: 16Gi}
            volumeMounts:
              - name: runs
                mountPath: /home/ray/runs
        volumes:
          - name: runs
            persistentVolumeClaim:
              claimName: uav-swarm-runs
  workerGroupSpecs:
    - groupName: rollout
      replicas: 2
      minReplicas: 1
      maxReplicas: 16
      rayStartParams: {}
      template:
        spec:
          containers:
            - name: ray-worker
              image: uav-swarm:0.1.0
              resources:
                requests: {cpu: "4", memory: 8Gi}
                limits: {cpu: "4", memory: 8Gi}
---
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: uav-swarm-runs
spec:
  # ReadWriteMany: the head writes the run folders, the control plane's replicas
  # (deploy/kubernetes/control-plane.yaml) read them for downloads. Use a class that offers
  # it (NFS, EFS, Filestore, CephFS).
  accessModes: [ReadWriteMany]
  resources:
    requests:
      storage: 20Gi
