# The control plane on Kubernetes, beside the RayCluster of deploy/kuberay/raycluster.yaml:
# two `swarm serve` replicas on one PostgreSQL database (one polls the runs' hosts, the other
# answers reads and takes over within a poll interval when the first dies), a Service in
# front of them, a Secret with the database URL and the token, and PostgreSQL itself as a
# StatefulSet (or, to use a database you already run, put its URL in the Secret and leave out
# the three PostgreSQL objects at the end).
#   kubectl apply -f deploy/kuberay/raycluster.yaml -f deploy/kubernetes/control-plane.yaml
#   kubectl port-forward svc/uav-swarm-control 8000:8000        # the API and the dashboard
#   swarm submit --preset mappo-vs-greedy --server http://localhost:8000 --token "$TOKEN"
# Replace both secrets' values before applying. For accounts instead of one shared token, set
# SWARM_ACCOUNTS to "true", drop SWARM_TOKEN, and make the first admin with
#   kubectl exec deploy/uav-swarm-control -- swarm admin add-user root --role admin
apiVersion: v1
kind: Secret
metadata:
  name: uav-swarm-control
type: Opaque
stringData:
  database-url: postgresql://swarm:CHANGE-ME-postgres-password@uav-swarm-postgres:5432/swarm
  token: CHANGE-ME-a-long-random-token
---
apiVersion: apps/v1
kind: Deployment
metadata:
  name: uav-swarm-control
  labels: {app: uav-swarm-control}
spec:
  replicas: 2
  selector:
    matchLabels: {app: uav-swarm-control}
  template:
    metadata:
      labels: {app: uav-swarm-control}
    spec:
      containers:
        - name: control-plane
          image: uav-swarm:0.1.0
          command:
            - swarm
            - serve
            - --host
            - 0.0.0.0
            - --port
            - "8000"
            - --ray-address
            - ray://uav-swarm-head-svc:10001
            - --data-dir
            - /home/ray/runs
          env:
            - name: SWARM_DATABASE_URL
              valueFrom:
                secretKeyRef: {name: uav-swarm-control, key: database-url}
            - name: SWARM_TOKEN
              valueFrom:
                secretKeyRef: {name: uav-swarm-control, key: token}
            - name: SWARM_ACCOUNTS
              value: "false"
            - name: SWARM_LOG_FORMAT
              value: json
          ports:
            - containerPort: 8000
              name: http
          readinessProbe:
            httpGet: {path: /healthz, port: http}
            periodSeconds: 5
          livenessProbe:
            httpGet: {path: /healthz, port: http}
            initialDelaySeconds: 60
            periodSeconds: 20
          resources:
            requests: {cpu: "1", memory: 2Gi}
            limits: {cpu: "2", memory: 4Gi}
          volumeMounts:
            # The run folders the hosts write on the head: shared, so downloads read them.
            - name: runs
              mountPath: /home/ray/runs
      volumes:
        - name: runs
          persistentVolumeClaim:
            claimName: uav-swarm-runs
---
apiVersion: v1
kind: Service
metadata:
  name: uav-swarm-control
spec:
  selector: {app: uav-swarm-control}
  ports:
    - name: http
      port: 8000
      targetPort: http
---
# PostgreSQL for the control plane (one instance; its data on a volume of its own).
apiVersion: v1
kind: Secret
metadata:
  name: uav-swarm-postgres
type: Opaque
stringData:
  password: CHANGE-ME-postgres-password
---
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: uav-swarm-postgres
  labels: {app: uav-swarm-postgres}
spec:
  serviceName: uav-swarm-postgres
  replicas: 1
  selector:
    matchLabels: {app: uav-swarm-postgres}
  template:
    metadata:
      labels: {app: uav-swarm-postgres}
    spec:
      containers:
        - name: postgres
          image: postgres:15.10
          env:
            - name: POSTGRES_USER
              value: swarm
            - name: POSTGRES_DB
              value: swarm
            - name: POSTGRES_PASSWORD
              valueFrom:
                secretKeyRef: {name: uav-swarm-postgres, key: password}
            - name: PGDATA
              value: /var/lib/postgresql/data/pgdata
          ports:
            - containerPort: 5432
              name: postgres
          readinessProbe:
            exec: {command: [pg_isready, -U, swarm, -d, swarm]}
            periodSeconds: 5
          volumeMounts:
            - name: data
              mountPath: /var/lib/postgresql/data
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: [ReadWriteOnce]
        resources:
          requests:
            storage: 10Gi
---
apiVersion: v1
kind: Service
metadata:
  name: uav-swarm-postgres
spec:
  selector: {app: uav-swarm-postgres}
  ports:
    - name: postgres
      port: 5432
      targetPort: postgres
