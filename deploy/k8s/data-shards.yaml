# The data stages of one ssil pipeline run as a Kubernetes Indexed Job: pod i runs
# `ssil pipeline --shard i/N` (JOB_COMPLETION_INDEX is 0-based, as --shard is), N = completions.
# Every pod writes into one run directory on a ReadWriteMany volume (the claim `ssil-runs`).
# When the Job has succeeded, apply train-report.yaml: the same run without --shard.
#
# Not run on a cluster by the project (it has none); `cargo xtask k8s-check` validates both
# manifests against the Kubernetes API schema. See docs/scale.md.
apiVersion: batch/v1
kind: Job
metadata:
  name: ssil-data
  labels:
    app.kubernetes.io/name: ssil
    app.kubernetes.io/component: data
spec:
  completionMode: Indexed
  completions: 4
  parallelism: 4
  backoffLimitPerIndex: 2
  maxFailedIndexes: 0
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ssil
        app.kubernetes.io/component: data
    spec:
      restartPolicy: Never
      containers:
        - name: ssil
          # An image with the `ssil` binary (cargo build --release -p pipeline) on its PATH.
          image: registry.example.com/ssil:latest
          command: ["/bin/sh", "-c"]
          # Keep the count equal to spec.completions.
          args:
            - exec ssil pipeline --out-dir /runs/exp1 --shard "${JOB_COMPLETION_INDEX}/4" --preset quick
          env:
            - name: RAYON_NUM_THREADS
              value: "2"
          resources:
            requests:
              cpu: "2"
              memory: 4Gi
            limits:
              memory: 8Gi
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: ssil-runs
