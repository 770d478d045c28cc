# The learner: one pod (a Job, so that it ends with the run), its gRPC Service, GPU via
# the nvidia.com/gpu limit. Probes use the learner's standard gRPC health service: NOT_SERVING
# while it loads its checkpoint or shuts down, SERVING in between.
apiVersion: v1
kind: Service
metadata:
  name: iob-learner
  namespace: iob
  labels:
    app.kubernetes.io/name: iob
    app.kubernetes.io/component: learner
spec:
  selector:
    app.kubernetes.io/name: iob
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50051
      targetPort: grpc
      protocol: TCP
---
apiVersion: batch/v1
kind: Job
metadata:
  name: iob-learner
  namespace: iob
  labels:
    app.kubernetes.io/name: iob
    app.kubernetes.io/component: learner
spec:
  parallelism: 1
  completions: 1
  # A restarted pod resumes from the checkpoint in the run folder (--or-resume).
  backoffLimit: 20
  template:
    metadata:
      labels:
        app.kubernetes.io/name: iob
        app.kubernetes.io/component: learner
    spec:
      restartPolicy: OnFailure
      # SIGTERM makes the learner write a final checkpoint; give it time to.
      terminationGracePeriodSeconds: 120
      containers:
        - name: learner
          image: iob
          args:
            - learner
            - --config
            - /etc/iob/run.toml
            - --out
            - /runs/k8s-push
            - --or-resume
            - --listen
            - 0.0.0.0:50051
          env:
            - name: IOB_TOKEN
              valueFrom:
                secretKeyRef:
                  name: iob-token
                  key: IOB_TOKEN
          ports:
            - name: grpc
              containerPort: 50051
              protocol: TCP
          resources:
            requests:
              cpu: "4"
              memory: 16Gi
            limits:
              memory: 32Gi
              nvidia.com/gpu: 1
          startupProbe:
            grpc:
              port: 50051
            periodSeconds: 5
            failureThreshold: 120   # up to 10 min to load a checkpoint and its replay
          readinessProbe:
            grpc:
              port: 50051
            periodSeconds: 10
          livenessProbe:
            grpc:
              port: 50051
            periodSeconds: 20
            failureThreshold: 6
          volumeMounts:
            - name: run-config
              mountPath: /etc/iob
              readOnly: true
            - name: runs
              mountPath: /runs
      volumes:
        - name: run-config
          configMap:
            name: iob-run
        - name: runs
          persistentVolumeClaim:
            claimName: iob-runs
