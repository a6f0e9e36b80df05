# Training, the open and closed loops and the report of the run whose data stages
# data-shards.yaml made: `ssil pipeline` without --shard on the same run directory reuses every
# shard's outputs and goes on. Apply it when the ssil-data Job has succeeded, for example
#   kubectl wait --for=condition=complete job/ssil-data --timeout=24h && kubectl apply -f train-report.yaml
apiVersion: batch/v1
kind: Job
metadata:
  name: ssil-train
  labels:
    app.kubernetes.io/name: ssil
    app.kubernetes.io/component: train
spec:
  completions: 1
  backoffLimit: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: ssil
        app.kubernetes.io/component: train
    spec:
      restartPolicy: Never
      containers:
        - name: ssil
          image: registry.example.com/ssil:latest
          command: ["ssil", "pipeline", "--out-dir", "/runs/exp1", "--preset", "quick"]
          env:
            - name: RAYON_NUM_THREADS
              value: "8"
          resources:
            requests:
              cpu: "8"
              memory: 16Gi
          volumeMounts:
            - name: runs
              mountPath: /runs
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: ssil-runs
