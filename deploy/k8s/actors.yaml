# The actors: an Indexed Job, one pod per actor; the completion index is the actor's
# index (its seeds). They reach the learner through the Service and wait for it (with
# jittered backoff) while it starts or restarts; they exit when the run is over.
apiVersion: batch/v1
kind: Job
metadata:
  name: iob-actors
  namespace: iob
  labels:
    app.kubernetes.io/name: iob
    app.kubernetes.io/component: actor
spec:
  completionMode: Indexed
  completions: 4      # = distributed.actors in run.toml
  parallelism: 4
  backoffLimitPerIndex: 10
  template:
    metadata:
      labels:
        app.kubernetes.io/name: iob
        app.kubernetes.io/component: actor
    spec:
      restartPolicy: OnFailure
      containers:
        - name: actor
          image: iob
          args:
            - actor
            - --config
            - /etc/iob/run.toml
            - --learner
            - iob-learner:50051
            - --index
            - $(JOB_COMPLETION_INDEX)
            - --give-up-after
            - "900"
          env:
            - name: JOB_COMPLETION_INDEX
              valueFrom:
                fieldRef:
                  fieldPath: metadata.annotations['batch.kubernetes.io/job-completion-index']
            - name: IOB_TOKEN
              valueFrom:
                secretKeyRef:
                  name: iob-token
                  key: IOB_TOKEN
          resources:
            requests:
              cpu: "1"
              memory: 2Gi
            limits:
              memory: 4Gi
          volumeMounts:
            - name: run-config
              mountPath: /etc/iob
              readOnly: true
      volumes:
        - name: run-config
          configMap:
            name: iob-run
