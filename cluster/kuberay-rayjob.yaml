# KubeRay RayJob: a cluster that runs one mpigen generation job and goes away (kubectl apply -f).
# Needs the KubeRay operator (>= 1.1) and an image with mpigen installed (see docs/cluster.md).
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
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"                # the driver never plans
        dashboard-host: "0.0.0.0"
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
