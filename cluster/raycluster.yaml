# KubeRay RayCluster for edpc_ray: a standing cluster to `ray job submit` to (see cluster/README.md).
# Needs the KubeRay operator >= 1.6 (authOptions.secretName; on 1.5.1 drop secretName and read the Secret the operator
# generates), the Secret edpc-ray-token and the objects of cluster/k8s-shared.yaml. Lines marked EDIT are yours.
#
# Token authentication: authOptions.mode=token makes the operator set RAY_AUTH_MODE=token and RAY_AUTH_TOKEN (from
# the Secret edpc-ray-token, key auth_token) in every Ray container, the autoscaler's and the job submitter's included.
# No public ingress: the head Service is ClusterIP (no LoadBalancer, no NodePort, no Ingress); reach the dashboard,
# the job server (8265) and MLflow with `kubectl port-forward`.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: edpc-ray
  labels:
    app.kubernetes.io/name: edpc-ray
spec:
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
