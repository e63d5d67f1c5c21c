# Ray cluster launcher config:  ray up deploy/cluster.yaml
# Then submit a run from your machine (see deploy/README.md):
#   ray job submit --address http://<head>:8265 -- \
#       swarm train --preset paper-maddpg --out /home/ray/runs/paper-maddpg
cluster_name: uav-swarm

max_workers: 8
upscaling_speed: 1.0
idle_timeout_minutes: 10

docker:
  image: uav-swarm:0.1.0 # built from deploy/Dockerfile and pushed where the nodes can pull it
  container_name: uav-swarm
  pull_before_run: true
  run_options:
    - --ulimit nofile=65536:65536

provider:
  type: aws
  region: eu-west-1
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    # The head runs the coordinator, the replay shards and the learners.
    resources: {}
    node_config:
      InstanceType: c7i.4xlarge
  gpu_learner:
    # Optional: learners are placed on a GPU when the cluster has one.
    min_workers: 0
    max_workers: 1
    resources: {}
    node_config:
      InstanceType: g5.2xlarge
    docker:
      worker_image: uav-swarm:0.1.0-gpu
  rollout:
    # Rollout workers spread over these nodes (scheduling strategy SPREAD).
    min_workers: 1
    max_workers: 8
    resources: {}
    node_config:
      InstanceType: c7i.4xlarge

head_node_type: head

file_mounts: {}
setup_commands: []
head_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --head --port=6379 --dashboard-host=0.0.0.0 --autoscaling-config=~/ray_bootstrap_config.yaml
worker_start_ray_commands:
  - ray stop
  - ulimit -n 65536; ray start --address=$RAY_HEAD_IP:6379
