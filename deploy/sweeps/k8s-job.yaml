# `rig sweep` as a Kubernetes Indexed Job: one pod per shard, the completion index is
# the shard (docs/src/sweeps.md, "Across machines"). The image holds the rig
# on PATH and this repository's deploy/ in its working directory. The shards write to
# one volume from many pods, on many nodes: the claim rig-sweep-results must be
# ReadWriteMany (NFS, CephFS, a cloud file share; a ReadWriteOnce block volume mounts
# on one node only, and the other pods never start). When the Job is complete, merge:
#
#   kubectl apply -f deploy/sweeps/k8s-job.yaml
#   kubectl wait --for=condition=complete --timeout=24h job/rig-sweep
#   kubectl run rig-sweep-merge --rm -i --restart=Never --image=rig:latest \
#     --overrides='{"apiVersion":"v1","spec":{"volumes":[{"name":"results","persistentVolumeClaim":{"claimName":"rig-sweep-results"}}],"containers":[{"name":"merge","image":"rig:latest","imagePullPolicy":"IfNotPresent","command":["sh","-c","rig sweep merge /results/merged /results/shard-*"],"volumeMounts":[{"name":"results","mountPath":"/results"}]}]}}'
#
# completions and the N of --shard K/N must be the same number. A pod that fails is
# retried and resumes its shard.
apiVersion: batch/v1
kind: Job
metadata:
  name: rig-sweep
  labels:
    app.kubernetes.io/name: rig-sweep
spec:
  completionMode: Indexed
  completions: 8
  parallelism: 8
  backoffLimit: 16
  template:
    metadata:
      labels:
        app.kubernetes.io/name: rig-sweep
    spec:
      restartPolicy: Never
      containers:
        - name: shard
          image: rig:latest
          # A tag pulled afresh would be `Always` for :latest: a locally built image
          # would never be found on a node without a registry.
          imagePullPolicy: IfNotPresent
          command:
            - sh
            - -c
            - rig sweep deploy/sweeps/robustness.toml --shard "$JOB_COMPLETION_INDEX/8" --jobs 4 --out "/results/shard-$JOB_COMPLETION_INDEX"
          resources:
            requests:
              cpu: "4"
              memory: 1Gi
            limits:
              memory: 2Gi
          volumeMounts:
            - name: results
              mountPath: /results
      volumes:
        - name: results
          persistentVolumeClaim:
            claimName: rig-sweep-results
