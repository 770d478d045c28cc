# kubectl apply -k deploy/k8s   (edit run.toml, token.env and the image first; README)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: iob
resources:
  - namespace.yaml
  - runs-pvc.yaml
  - learner.yaml
  - actors.yaml
configMapGenerator:
  - name: iob-run
    files:
      - run.toml
secretGenerator:
  - name: iob-token
    envs:
      - token.env
images:
  # Built from deploy/Dockerfile (the CUDA variant for the learner) and pushed to your
  # registry: replace newName/newTag.
  - name: iob
    newName: registry.example.com/iob
    newTag: 0.1.0-cuda
