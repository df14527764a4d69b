# The whole active loop as one KubeRay RayJob: KubeRay creates the cluster, submits
# `python jobs/active_loop.py --config configs/cluster.yaml`, and deletes the cluster after.
#
#   kubectl apply -f deploy/k8s-common.yaml      # once: ConfigMap + PVC (Secrets: see that file)
#   kubectl apply -f deploy/rayjob.yaml
#   kubectl get rayjob activelo-loop -w          # JOB STATUS ... SUCCEEDED
#   kubectl logs -f job/activelo-loop            # the submitter follows the driver's log
#
# Results land on the shared volume (storage.root /mnt/activelo/runs) and the MLflow server.
# To run on the long-lived cluster of deploy/raycluster.yaml instead, delete rayClusterSpec and set
#   clusterSelector: {ray.io/cluster: activelo}
# Ray version: rayVersion and every image tag match ray[...]==2.60.0 in pyproject.toml.
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: activelo-loop
  labels:
    app.kubernetes.io/part-of: activelo
spec:
  entrypoint: python jobs/active_loop.py --config configs/cluster.yaml
  # The repo as baked into the image (deploy/Dockerfile), uploaded from the submitter pod as the
  # job's working dir; the same excludes as deploy/runtime_env.yaml.
  runtimeEnvYAML: |
    working_dir: /home/ray/activelo-dist
    excludes: ["runs/", "mlruns/", "mlflow.db", "*.parquet", "*.bin", ".git/", "**/__pycache__/", ".pytest_cache/", "*.egg-info/"]
  submissionMode: K8sJobMode
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  activeDeadlineSeconds: 172800       # 48 h for the whole benchmark
  backoffLimit: 0                     # a restarted job resumes from the run state anyway: resubmit by hand
  submitterPodTemplate:
    metadata:
      labels:
        app.kubernetes.io/part-of: activelo
    spec:
      restartPolicy: Never
      containers:
        - name: ray-job-submitter
          image: registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0   # PLACEHOLDER registry
          env:
            - name: RAY_AUTH_MODE
              value: "token"
            - name: RAY_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: activelo-ray-token
                  key: auth_token
          resources:
            requests:
              cpu: 500m
              memory: 512Mi
            limits:
              cpu: "1"
              memory: 1Gi
  rayClusterSpec:
    rayVersion: "2.60.0"
    # KubeRay >= 1.5.1 can inject RAY_AUTH_MODE/RAY_AUTH_TOKEN itself instead of the env below:
    # authOptions:
    #   mode: token
    enableInTreeAutoscaling: true
    autoscalerOptions:
      upscalingMode: Default
      idleTimeoutSeconds: 300
      env:
        - name: RAY_AUTH_MODE
          value: "token"
        - name: RAY_AUTH_TOKEN
          valueFrom:
            secretKeyRef:
              name: activelo-ray-token
              key: auth_token
    headGroupSpec:
      serviceType: ClusterIP            # reachable inside the cluster only; use kubectl port-forward
      rayStartParams:
        num-cpus: "0"                   # the head schedules no tasks: it runs GCS, dashboard, the job driver
        # Inside the pod network only (ClusterIP); workers, the RayJob submitter and the operator
        # reach the dashboard through the service, and every request needs the token.
        dashboard-host: "0.0.0.0"
      template:
        metadata:
          labels:
            app.kubernetes.io/part-of: activelo
        spec:
          containers:
            - name: ray-head
              image: registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0   # PLACEHOLDER registry; built from deploy/Dockerfile
              imagePullPolicy: IfNotPresent
              env:
                - name: RAY_AUTH_MODE
                  value: "token"
                - name: RAY_AUTH_TOKEN
                  valueFrom:
                    secretKeyRef:
                      name: activelo-ray-token
                      key: auth_token
              envFrom:
                - configMapRef:
                    name: activelo-env
                - secretRef:
                    name: activelo-mlflow-credentials
                    optional: true
                # s3:// storage.root without a workload identity:
                # - secretRef:
                #     name: activelo-s3-credentials
                #     optional: true
              ports:
                - containerPort: 6379
                  name: gcs-server
                - containerPort: 8265
                  name: dashboard
                - containerPort: 10001
                  name: client
              resources:
                requests:
                  cpu: "4"
                  memory: 16Gi
                limits:
                  cpu: "4"
                  memory: 16Gi
              volumeMounts:
                - name: activelo-shared
                  mountPath: /mnt/activelo
                - name: dshm
                  mountPath: /dev/shm
              lifecycle:
                preStop:
                  exec:
                    command: ["/bin/sh", "-c", "ray stop"]
          volumes:
            - name: activelo-shared
              persistentVolumeClaim:
                claimName: activelo-shared
            - name: dshm
              emptyDir:
                medium: Memory
                sizeLimit: 4Gi
    workerGroupSpecs:
      # CPU workers: Ray Data (ITSS features, AIS scoring actors, preprocessing), synthetic pool.
      - groupName: cpu
        replicas: 2
        minReplicas: 0
        maxReplicas: 8
        rayStartParams: {}
        template:
          metadata:
            labels:
              app.kubernetes.io/part-of: activelo
          spec:
            containers:
              - name: ray-worker
                image: registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0
                imagePullPolicy: IfNotPresent
                env:
                  - name: RAY_AUTH_MODE
                    value: "token"
                  - name: RAY_AUTH_TOKEN
                    valueFrom:
                      secretKeyRef:
                        name: activelo-ray-token
                        key: auth_token
                envFrom:
                  - configMapRef:
                      name: activelo-env
                  - secretRef:
                      name: activelo-mlflow-credentials
                      optional: true
                resources:
                  requests:
                    cpu: "8"
                    memory: 32Gi
                  limits:
                    cpu: "8"
                    memory: 32Gi
                volumeMounts:
                  - name: activelo-shared
                    mountPath: /mnt/activelo
                  - name: dshm
                    mountPath: /dev/shm
                lifecycle:
                  preStop:
                    exec:
                      command: ["/bin/sh", "-c", "ray stop"]
            volumes:
              - name: activelo-shared
                persistentVolumeClaim:
                  claimName: activelo-shared
              - name: dshm
                emptyDir:
                  medium: Memory
                  sizeLimit: 8Gi
      # GPU workers: Ray Train DDP (train.num_workers = replicas x GPUs per pod; train.use_gpu: true).
      - groupName: gpu
        replicas: 2
        minReplicas: 0
        maxReplicas: 4
        rayStartParams: {}              # num-gpus comes from the nvidia.com/gpu limit
        template:
          metadata:
            labels:
              app.kubernetes.io/part-of: activelo
          spec:
            tolerations:
              - key: nvidia.com/gpu
                operator: Exists
                effect: NoSchedule
            containers:
              - name: ray-worker
                image: registry.example.com/activelo/activelo-dist:0.1.0-ray2.60.0
                imagePullPolicy: IfNotPresent
                env:
                  - name: RAY_AUTH_MODE
                    value: "token"
                  - name: RAY_AUTH_TOKEN
                    valueFrom:
                      secretKeyRef:
                        name: activelo-ray-token
                        key: auth_token
                envFrom:
                  - configMapRef:
                      name: activelo-env
                  - secretRef:
                      name: activelo-mlflow-credentials
                      optional: true
                resources:
                  requests:
                    cpu: "8"
                    memory: 48Gi
                    nvidia.com/gpu: "1"
                  limits:
                    cpu: "8"
                    memory: 48Gi
                    nvidia.com/gpu: "1"
                volumeMounts:
                  - name: activelo-shared
                    mountPath: /mnt/activelo
                  - name: dshm
                    mountPath: /dev/shm
                lifecycle:
                  preStop:
                    exec:
                      command: ["/bin/sh", "-c", "ray stop"]
            volumes:
              - name: activelo-shared
                persistentVolumeClaim:
                  claimName: activelo-shared
              - name: dshm
                emptyDir:
                  medium: Memory
                  sizeLimit: 16Gi
