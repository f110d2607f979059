# Ray cluster launcher config for AWS (ray up cluster/aws.yaml). See docs/cluster.md.
# The head runs the driver only (num_cpus 0); workers plan. 80 x c6i.8xlarge = 2,560 vCPUs.
cluster_name: mpigen
max_workers: 80
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  cache_stopped_nodes: false

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    resources: {"CPU": 0}          # the driver never plans; keep tasks off the head
    node_config:
      InstanceType: m6i.2xlarge
      ImageId: ami-0a3c3a20c09d6f377    # Ubuntu 22.04 (us-west-2); replace for your region
      IamInstanceProfile: {Name: mpigen-s3-writer}   # lets the driver write s3:// datasets
  worker:
    min_workers: 0
    max_workers: 80
    resources: {}
    node_config:
      InstanceType: c6i.8xlarge
      ImageId: ami-0a3c3a20c09d6f377
      IamInstanceProfile: {Name: mpigen-s3-writer}
      InstanceMarketOptions: {MarketType: spot}   # tasks are retried and the job resumes: spot is fine

head_node_type: head

file_mounts:
  /home/ubuntu/mpigen: .             # this checkout (pyproject + packages + configs)

setup_commands:
  - sudo apt-get update -y && sudo apt-get install -y python3.11 python3.11-venv
  - python3.11 -m venv ~/venv
  - ~/venv/bin/pip install -q torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
  - ~/venv/bin/pip install -q -e "/home/ubuntu/mpigen[s3]"
  - ~/venv/bin/mpigen warmup                 # numba kernels into the cache once (~45 s), not in every first task

head_start_ray_commands:
  - ~/venv/bin/ray stop
  - ~/venv/bin/ray start --head --port=6379 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml --disable-usage-stats

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379 --disable-usage-stats

# The driver starts one solver actor per worker CPU it sees when the job starts (ray.num_workers,
# default: the cluster's CPUs then). With min_workers 0, set `ray: {num_workers: 2560}` in the job
# config (pending actors make the autoscaler add the nodes), or submit once `ray status` shows them.
# Submit the job (from your machine, after `ray up cluster/aws.yaml` and `ray dashboard cluster/aws.yaml`):
#   ray job submit --address http://127.0.0.1:8265 --working-dir . -- \
#     mpigen generate --config configs/paper.yaml --address auto --out s3://BUCKET/mpigen/paper-v1 --resume
