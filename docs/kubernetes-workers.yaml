# autorl workers as a Kubernetes Job (the "work queue" pattern): `parallelism` pods each run
# `autorl-worker --exit-when-idle` against one autorl server; a pod exits 0 once no trial can
# come to it (none queued, no room for another, and every trial other pods hold renewed by its
# holder), and the Job is complete when its pods have all finished.
#
#   kubectl create secret generic autorl --from-literal=token="$AUTORL_TOKEN"
#   kubectl apply -f docs/kubernetes-workers.yaml
#   autorl run examples/paper-humanoid-sac.toml --server "$AUTORL_SERVER" --detach
#
# A pod that is evicted or deleted gets SIGTERM and gives its trial back to the queue within
# terminationGracePeriodSeconds; one that is killed outright loses its lease, and the trial is
# handed out again when the lease expires (AUTORL_LEASE_SECONDS on the server, 300 s).
apiVersion: batch/v1
kind: Job
metadata:
  name: autorl-workers
spec:
  parallelism: 100            # n_mc: as many as the studies' parallel trials
  backoffLimit: 1000          # a crashed pod is replaced; its trial comes back to the queue
  template:
    spec:
      restartPolicy: OnFailure
      terminationGracePeriodSeconds: 60
      containers:
        - name: worker
          image: autorl:latest  # built from the repository's Dockerfile, pushed to your registry
          command: ["autorl-worker", "--exit-when-idle", "--poll-max", "30"]
          env:
            - name: AUTORL_SERVER
              value: http://autorl-server:8765   # a Service in front of `autorl server`
            - name: AUTORL_TOKEN
              valueFrom:
                secretKeyRef:
                  name: autorl
                  key: token
            - name: MUJOCO_GL
              value: egl
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
              # nvidia.com/gpu: 1   # SAC trains on the GPU when there is one (--device auto)
