# A long-lived Ray cluster for activelo-dist on Kubernetes (KubeRay operator >= 1.1).
#
#   kubectl apply -f deploy/k8s-common.yaml      # ConfigMap + PVC (Secrets: see that file)
#   kubectl apply -f deploy/raycluster.yaml
#   kubectl port-forward svc/activelo-head-svc 8265:8265   # binds 127.0.0.1:8265 on your machine
#   RAY_AUTH_MODE=token RAY_AUTH_TOKEN_PATH=~/.ray/auth_token ray job submit \
#     --address http://127.0.0.1:8265 --runtime-env deploy/runtime_env.yaml \
#     -- python jobs/active_loop.py --config configs/cluster.yaml
#
# Security: Ray token auth on every container (RAY_AUTH_TOKEN from the activelo-ray-token
# Secret); the head is a ClusterIP service only (no LoadBalancer, no Ingress); MLflow
# credentials only from a Secret. deploy/networkpolicy.yaml narrows who may reach the head.
# Ray version: rayVersion and every image tag match ray[...]==2.60.0 in pyproject.toml.
apiVersion: ray.io/v1
kind: RayCluster
metadata:
  name: activelo
  labels:
    app.kubernetes.io/part-of: activelo
spec:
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
