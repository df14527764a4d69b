# Optional hardening: only pods of this deployment (label app.kubernetes.io/part-of: activelo:
# head, workers, RayJob submitter) and the KubeRay operator may reach the Ray pods. Token auth
# stays on either way; `kubectl port-forward` goes through the kubelet and is not affected.
#
#   kubectl apply -f deploy/networkpolicy.yaml
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: activelo-ray-ingress
  labels:
    app.kubernetes.io/part-of: activelo
spec:
  podSelector:
    matchLabels:
      app.kubernetes.io/part-of: activelo
  policyTypes: ["Ingress"]
  ingress:
    - from:
        - podSelector:
            matchLabels:
              app.kubernetes.io/part-of: activelo
    # The KubeRay operator polls the dashboard (job status) and probes the head.
    - from:
        - namespaceSelector:
            matchLabels:
              kubernetes.io/metadata.name: kuberay-operator   # PLACEHOLDER: the operator's namespace
      ports:
        - port: 8265
          protocol: TCP
