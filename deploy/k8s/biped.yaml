# biped-a3c on Kubernetes: the param-server (a 1-replica StatefulSet with
# its run directory on a volume claim, behind a headless Service), a zenoh
# router on every node (a DaemonSet, reached node-locally through a Service
# with internalTrafficPolicy: Local) and the workers (a Deployment) that
# connect to their node's router. Secrets come from deploy/k8s/make-secrets
# (make-certs' output); the configs from two ConfigMaps (README, "Across
# hosts"). Validated offline here (kubernetes-validate --strict), not run.
apiVersion: v1
kind: Namespace
metadata:
  name: biped-a3c
---
apiVersion: v1
kind: Service
metadata:
  name: param-server            # the name in the server's certificate
  namespace: biped-a3c
  labels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: param-server }
spec:
  clusterIP: None               # headless: the StatefulSet's pod itself
  selector: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: param-server }
  ports:
    - { name: zenoh-quic, port: 7447, protocol: UDP }
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: param-server
  namespace: biped-a3c
spec:
  serviceName: param-server
  replicas: 1
  selector:
    matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: param-server }
  template:
    metadata:
      labels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: param-server }
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001                       # the secrets' files and the run volume
        seccompProfile: { type: RuntimeDefault }
      terminationGracePeriodSeconds: 20      # SIGTERM: it writes a checkpoint, then exits
      containers:
        - name: param-server
          image: biped-a3c:latest
          imagePullPolicy: IfNotPresent
          workingDir: /                      # the zenoh configs name deploy/zenoh/... from here
          args: ["param-server", "--config", "/configs/cluster.toml", "--run-dir", "/runs/cluster",
                 "--listen", "quic/0.0.0.0:7447", "--no-shared-memory"]
          ports:
            - { name: zenoh-quic, containerPort: 7447, protocol: UDP }
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          resources:
            requests: { cpu: "1", memory: 256Mi }
            limits: { cpu: "2", memory: 1Gi }
          # alive: its liveliness token is visible (the watcher's credential,
          # over the pod's loopback, which no NetworkPolicy filters)
          readinessProbe: &server-probe
            exec:
              command: ["/biped", "health", "--connect", "quic/127.0.0.1:7447", "--run", "cluster",
                        "--role", "server", "--timeout", "4", "--zenoh-config", "deploy/zenoh/certs/watcher.json5"]
            periodSeconds: 10
            timeoutSeconds: 6
          livenessProbe:
            <<: *server-probe
            initialDelaySeconds: 10
            failureThreshold: 6
          volumeMounts:
            - { name: runs, mountPath: /runs }
            - { name: tmp, mountPath: /tmp }
            - { name: configs, mountPath: /configs, readOnly: true }
            - { name: zenoh, mountPath: /deploy/zenoh/server.json5, subPath: server.json5, readOnly: true }
            - { name: secrets, mountPath: /deploy/zenoh/certs, readOnly: true }
      volumes:
        - { name: tmp, emptyDir: { medium: Memory, sizeLimit: 64Mi } }
        - { name: configs, configMap: { name: biped-configs } }
        - { name: zenoh, configMap: { name: biped-zenoh } }
        - { name: secrets, secret: { secretName: biped-server, defaultMode: 0440 } }
  volumeClaimTemplates:
    - metadata: { name: runs }
      spec:
        accessModes: [ReadWriteOnce]
        resources: { requests: { storage: 1Gi } }
---
apiVersion: v1
kind: Service
metadata:
  name: router                  # each worker reaches the router on its own node
  namespace: biped-a3c
  labels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
spec:
  selector: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
  internalTrafficPolicy: Local
  ports:
    - { name: zenoh-tcp, port: 7448, targetPort: 7448, protocol: TCP }
---
apiVersion: apps/v1
kind: DaemonSet
metadata:
  name: router
  namespace: biped-a3c
spec:
  selector:
    matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
  template:
    metadata:
      labels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001                       # the secrets' files readable by the group only
        seccompProfile: { type: RuntimeDefault }
      containers:
        - name: router
          image: biped-a3c:latest
          imagePullPolicy: IfNotPresent
          workingDir: /
          args: ["router", "--listen", "tcp/0.0.0.0:7448", "--connect", "quic/param-server:7447",
                 "--zenoh-config", "deploy/zenoh/router.json5", "--login-file", "deploy/zenoh/certs/router.user",
                 "--no-shared-memory"]
          ports:
            - { name: zenoh-tcp, containerPort: 7448, protocol: TCP }
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          resources:
            requests: { cpu: 250m, memory: 64Mi }
            limits: { cpu: "1", memory: 512Mi }
          readinessProbe: &router-probe
            tcpSocket: { port: 7448 }
            periodSeconds: 10
          livenessProbe:
            <<: *router-probe
            initialDelaySeconds: 5
          volumeMounts:
            - { name: tmp, mountPath: /tmp }
            - { name: zenoh, mountPath: /deploy/zenoh/router.json5, subPath: router.json5, readOnly: true }
            - { name: secrets, mountPath: /deploy/zenoh/certs, readOnly: true }
      volumes:
        - { name: tmp, emptyDir: { medium: Memory, sizeLimit: 64Mi } }
        - { name: zenoh, configMap: { name: biped-zenoh } }
        - { name: secrets, secret: { secretName: biped-router, defaultMode: 0440 } }
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: worker
  namespace: biped-a3c
spec:
  replicas: 4
  selector:
    matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: worker }
  template:
    metadata:
      labels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: worker }
    spec:
      automountServiceAccountToken: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001                       # the secrets' files readable by the group only
        seccompProfile: { type: RuntimeDefault }
      containers:
        - name: worker
          image: biped-a3c:latest
          imagePullPolicy: IfNotPresent
          workingDir: /
          # the worker retries its connection: no ordering against the router
          args: ["worker", "--config", "/configs/cluster.toml", "--connect", "tcp/router:7448",
                 "--zenoh-config", "deploy/zenoh/certs/worker.json5", "--no-shared-memory"]
          securityContext:
            readOnlyRootFilesystem: true
            allowPrivilegeEscalation: false
            capabilities: { drop: [ALL] }
          resources:
            requests: { cpu: "1", memory: 256Mi }
            limits: { cpu: "1", memory: 1Gi }
          # alive: this pod's worker shows its liveliness token
          readinessProbe: &worker-probe
            exec:
              command: ["/biped", "health", "--connect", "tcp/router:7448", "--run", "cluster",
                        "--role", "worker", "--timeout", "4", "--zenoh-config", "deploy/zenoh/certs/worker.json5"]
            periodSeconds: 10
            timeoutSeconds: 6
          livenessProbe:
            <<: *worker-probe
            initialDelaySeconds: 20
            failureThreshold: 6
          volumeMounts:
            - { name: tmp, mountPath: /tmp }
            - { name: configs, mountPath: /configs, readOnly: true }
            - { name: secrets, mountPath: /deploy/zenoh/certs, readOnly: true }
      volumes:
        - { name: tmp, emptyDir: { medium: Memory, sizeLimit: 64Mi } }
        - { name: configs, configMap: { name: biped-configs } }
        - { name: secrets, secret: { secretName: biped-worker, defaultMode: 0440 } }
---
# Default deny: no pod of the namespace takes traffic it is not given below.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: default-deny
  namespace: biped-a3c
spec:
  podSelector: {}
  policyTypes: [Ingress]
---
# The server's zenoh port: the routers only.
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: param-server-from-routers
  namespace: biped-a3c
spec:
  podSelector:
    matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: param-server }
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
      ports:
        - { port: 7447, protocol: UDP }
---
# The routers' zenoh port: the cluster's own pods (workers, and watchers
# started in the namespace with the label app.kubernetes.io/name: biped-a3c).
apiVersion: networking.k8s.io/v1
kind: NetworkPolicy
metadata:
  name: router-from-cluster-pods
  namespace: biped-a3c
spec:
  podSelector:
    matchLabels: { app.kubernetes.io/name: biped-a3c, app.kubernetes.io/component: router }
  policyTypes: [Ingress]
  ingress:
    - from:
        - podSelector:
            matchLabels: { app.kubernetes.io/name: biped-a3c }
      ports:
        - { port: 7448, protocol: TCP }
