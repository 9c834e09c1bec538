# madiff prepare as a Kubernetes Indexed Job: pod k prepares shard k of N. See docs/prepare.md.
#
#   kubectl apply -f deploy/k8s/prepare-job.yaml
#
# Edit before applying: the image (one with the `madiff` binary), the dataset volume, the
# arguments, and N in both `completions` and MADIFF_SHARD_COUNT (Kubernetes gives each pod its
# JOB_COMPLETION_INDEX but not the number of completions). A pod exits 1 when one of its clips
# failed (listed in <root>/prepare-report-shard-I-of-N.json); a retried pod skips the clips
# already written.
apiVersion: batch/v1
kind: Job
metadata:
  name: madiff-prepare
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimitPerIndex: 1
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: prepare
          image: registry.example.com/madiff:latest
          command: ["madiff", "prepare"]
          args:
            - --format=egopat3d
            - --root=/data/EgoPAT3D-postproc
            - --split=train
            - --homographies
            - --jobs=4
            - --quiet
          env:
            - name: MADIFF_SHARD_COUNT
              value: "8" # = spec.completions
            - name: RUST_LOG
              value: info
          resources:
            requests:
              cpu: "4"
              memory: 4Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: madiff-datasets
