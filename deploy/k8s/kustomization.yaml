# kubectl apply -k deploy/k8s   (set the image with `kustomize edit set image sextant=REG/sextant:TAG`)
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: sextant
labels:
  - pairs:
      app.kubernetes.io/part-of: sextant
    includeSelectors: false
resources:
  - namespace.yaml
  - deployment.yaml
  - service.yaml
  - hpa.yaml
images:
  - name: sextant
    newTag: 0.1.0
