# The run folder (checkpoints, CSVs, TensorBoard events): survives learner pod restarts,
# so a restarted learner resumes (`--or-resume`).
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: iob-runs
  namespace: iob
spec:
  accessModes:
    - ReadWriteOnce
  resources:
    requests:
      storage: 50Gi
