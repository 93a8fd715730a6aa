# KubeRay RayJob: one paper run (noise rate 3) on a cluster of its own, deleted when the run ends (see README.md).
# Needs the KubeRay operator >= 1.6, the Secret edpc-ray-token and the objects of cluster/k8s-shared.yaml.
# rayClusterSpec is the same as raycluster.yaml's (keep the two in step). Lines marked EDIT are yours.
#
# The submitter (a Kubernetes Job in the head's image, K8sJobMode) runs `ray job submit` with the token from
# authOptions; working_dir /app is the project inside the image, so configs/paper.yaml resolves as in the repository.
# Checkpoints go to the ReadWriteMany volume at /mnt/edpc (or: --set storage_path=s3://YOUR_BUCKET/edpc with pod
# credentials for the bucket); metrics to the MLflow Service edpc-mlflow.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: edpc-paper-noise3
  labels:
    app.kubernetes.io/name: edpc-ray
spec:
  submissionMode: K8sJobMode
  entrypoint: >-
    python -m edpc_ray.main train --config configs/paper.yaml --set env.noise_rate=3
    --set storage_path=/mnt/edpc/runs
  runtimeEnvYAML: |
    working_dir: /app
  backoffLimit: 0
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  rayClusterSpec:
    rayVersion: "2.61.0"                           # the Ray version inside the image
    authOptions:
      mode: token
      secretName: edpc-ray-token
    enableInTreeAutoscaling: true
    autoscalerOptions:
      idleTimeoutSeconds: 300
      upscalingMode: Default
    headGroupSpec:
      serviceType: ClusterIP
      rayStartParams:
        # Inside the pod network only (the head Service is ClusterIP): workers, the job submitter and port-forward.
        dashboard-host: "0.0.0.0"
        # Keep training off the head; the driver and the controller actor (0 CPUs) still run here.
        num-cpus: "0"
      template:
        metadata:
          labels:
            app.kubernetes.io/name: edpc-ray
        spec:
          securityContext:
            runAsNonRoot: true
            runAsUser: 1000
            runAsGroup: 1000
            fsGroup: 1000
          containers:
            - name: ray-head
              image: ghcr.io/YOUR_ORG/edpc-ray:0.1.0          # EDIT: the image built from ../Dockerfile
              env:
                - name: MLFLOW_TRACKING_URI
                  value: http://edpc-mlflow:5000              # the Service of cluster/k8s-shared.yaml
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              resources:
                requests: {cpu: "2", memory: 8Gi}
                limits: {cpu: "2", memory: 8Gi}
              securityContext:
                allowPrivilegeEscalation: false
              volumeMounts:
                - name: checkpoints
                  mountPath: /mnt/edpc
                - name: shm
                  mountPath: /dev/shm
          volumes:
            - name: checkpoints
              persistentVolumeClaim:
                claimName: edpc-checkpoints                  # ReadWriteMany: every pod reads every checkpoint
            - name: shm
              emptyDir:
                medium: Memory
    workerGroupSpecs:
      - groupName: cpu
        replicas: 1
        minReplicas: 0
        maxReplicas: 8                                       # EDIT: the most CPU worker pods
        rayStartParams: {}
        template:
          metadata:
            labels:
              app.kubernetes.io/name: edpc-ray
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
              runAsGroup: 1000
              fsGroup: 1000
            containers:
              - name: ray-worker
                image: ghcr.io/YOUR_ORG/edpc-ray:0.1.0        # EDIT: same image
                env:
                  - name: MLFLOW_TRACKING_URI
                    value: http://edpc-mlflow:5000
                resources:
                  requests: {cpu: "8", memory: 16Gi}
                  limits: {cpu: "8", memory: 16Gi}
                securityContext:
                  allowPrivilegeEscalation: false
                volumeMounts:
                  - name: checkpoints
                    mountPath: /mnt/edpc
                  - name: shm
                    mountPath: /dev/shm
            volumes:
              - name: checkpoints
                persistentVolumeClaim:
                  claimName: edpc-checkpoints
              - name: shm
                emptyDir:
                  medium: Memory
      # Optional GPU workers, none until a run asks for GPUs (--set individual.device=cuda).
      - groupName: gpu
        replicas: 0
        minReplicas: 0
        maxReplicas: 2                                       # EDIT
        rayStartParams: {}
        template:
          metadata:
            labels:
              app.kubernetes.io/name: edpc-ray
          spec:
            securityContext:
              runAsNonRoot: true
              runAsUser: 1000
              runAsGroup: 1000
              fsGroup: 1000
            tolerations:
              - key: nvidia.com/gpu
                operator: Exists
                effect: NoSchedule
            containers:
              - name: ray-worker
                image: ghcr.io/YOUR_ORG/edpc-ray:0.1.0-cu128  # EDIT: an image with a CUDA torch
                env:
                  - name: MLFLOW_TRACKING_URI
                    value: http://edpc-mlflow:5000
                resources:
                  requests: {cpu: "4", memory: 16Gi, nvidia.com/gpu: "1"}
                  limits: {cpu: "4", memory: 16Gi, nvidia.com/gpu: "1"}
                securityContext:
                  allowPrivilegeEscalation: false
                volumeMounts:
                  - name: checkpoints
                    mountPath: /mnt/edpc
                  - name: shm
                    mountPath: /dev/shm
            volumes:
              - name: checkpoints
                persistentVolumeClaim:
                  claimName: edpc-checkpoints
              - name: shm
                emptyDir:
                  medium: Memory
