# KubeRay RayJob: a cluster that runs one mpigen generation job and goes away (kubectl apply -f).
# Needs the KubeRay operator (>= 1.5: SidecarMode) and an image with mpigen installed (see docs/cluster.md).
# Security: Ray's job API (dashboard, 8265) is unauthenticated and runs any command it is sent, so it
# listens on 127.0.0.1 in the head pod only; the submitter runs as a sidecar of the head pod and
# reaches it there. Humans reach it with `kubectl port-forward` (docs/cluster.md, "Security").
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: mpigen-paper-v1
spec:
  entrypoint: >-
    mpigen generate --config /configs/paper.yaml --address auto
    --out s3://CHANGE-ME/mpigen/paper-v1 --resume
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  backoffLimit: 3                    # a failed driver is restarted; --resume continues its dataset
  submissionMode: SidecarMode        # the submitter talks to the job API over the pod's loopback
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"                # the driver never plans
        dashboard-host: "127.0.0.1"  # never 0.0.0.0: the job API stays inside the head pod
      template:
        spec:
          serviceAccountName: mpigen-s3-writer   # IRSA / workload identity for the object store
          containers:
            - name: ray-head
              image: ghcr.io/CHANGE-ME/mpigen:0.1.0
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              volumeMounts:
                - {name: job-config, mountPath: /configs}
          volumes:
            - name: job-config
              configMap: {name: mpigen-job-config}   # kubectl create configmap mpigen-job-config --from-file=configs/paper.yaml
    workerGroupSpecs:
      - groupName: planners
        replicas: 80
        minReplicas: 0
        maxReplicas: 80
        rayStartParams: {}
        template:
          spec:
            serviceAccountName: mpigen-s3-writer
            containers:
              - name: ray-worker
                image: ghcr.io/CHANGE-ME/mpigen:0.1.0
                resources:
                  requests: {cpu: "32", memory: 64Gi}
                  limits: {cpu: "32", memory: 64Gi}
