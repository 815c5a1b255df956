// pihr ↔ HaRT adapter (needs UnityEngine; outside Unity the tests type-check it against stub
// UnityEngine types). See docs/unity.md.
//
// Every frame: the tracked real hand, converted to the table frame, goes to the server as a pose
// (at poseRateHz); the virtual hand is placed at real hand + the local body warp's offset
// (Pihr.BodyWarp, computed from the last plan, so the rendered hand never waits for the
// network). Every plan feeds a HaRT-style redirection target: the real target, the virtual target
// and the warp origin transforms (e.g. the realPosition / virtualPosition of a HaRT
// VirtualToRealConnection and the RedirectionManager's warpOrigin). A reset prompt object is
// shown at the reset point from reset_prompt until reset_clear.
//
// Coordinates: the table frame is right-handed and z-up (x right, y away from the user, z up);
// Unity is left-handed and y-up. With `tableOrigin` calibrated on the table's corner (+x along
// the table's x edge, +z along its y edge, +y up, scale 1), a point local to it (ux, uy, uz) is
// the table point [ux, uz, uy], and back (Pihr.TableFrame).
using System;
using System.Collections.Generic;
using UnityEngine;
using UnityEngine.Events;

namespace Pihr.Components
{
    /// <summary>A scene thing by its id in the pihr scene file (a prop "R1", an object "V3").</summary>
    [Serializable]
    public class SceneBinding
    {
        public string id;
        public Transform transform;
    }

    [AddComponentMenu("pihr/HaRT Adapter")]
    [DefaultExecutionOrder(10000)]  // late: after HaRT's RedirectionManager has written the virtual hand
    public sealed class HartAdapter : MonoBehaviour
    {
        [Header("Server")]
        [Tooltip("pihr serve listens on ws://127.0.0.1:8765/ws by default")]
        public string serverUrl = "ws://127.0.0.1:8765/ws";
        [Tooltip("This user's id in the scene file (u1, u2, …)")]
        public string user = "u1";
        [Tooltip("The user's token: from the scene file ([[users]] token) or printed by pihr serve")]
        public string token = "";
        [Tooltip("Leave empty when the server runs one session")]
        public string session = "";
        [Tooltip("wss:// only: the SHA-256 fingerprint pihr cert printed (the one server certificate to trust)")]
        public string tlsFingerprint = "";
        public bool connectOnEnable = true;

        [Header("Table calibration")]
        [Tooltip("On the table's corner (the table frame's origin): +X along the table's x edge (right), " +
                 "+Z along its y edge (away from the user), +Y up, scale 1. Empty: the world frame is the table frame.")]
        public Transform tableOrigin;

        [Header("Hands")]
        [Tooltip("The tracked (physical) hand")]
        public Transform realHand;
        [Tooltip("The rendered hand: real hand + the warp's offset, every frame")]
        public Transform virtualHand;
        [Tooltip("Warp the virtual hand locally (off: leave the virtual hand to another script, e.g. HaRT's technique)")]
        public bool applyWarp = true;
        public bool copyRotation = true;

        [Header("HaRT redirection target (optional)")]
        [Tooltip("Set to where the real hand must go: the reset point while a reset is pending, then the plan's physical target " +
                 "(e.g. a VirtualToRealConnection's realPosition)")]
        public Transform realTarget;
        [Tooltip("Set to where the virtual hand goes (e.g. a VirtualToRealConnection's virtualPosition)")]
        public Transform virtualTarget;
        [Tooltip("Set to where the redirection under way starts (e.g. the RedirectionManager's warpOrigin)")]
        public Transform warpOrigin;
        [Tooltip("Height (m) above the table plane for the target transforms (pihr plans on the plane, z = 0)")]
        public float targetHeight = 0f;

        [Header("Reset")]
        [Tooltip("Shown at the reset point from reset_prompt until reset_clear")]
        public GameObject resetPrompt;
        [Tooltip("Shown at the rest point while the server waits for the virtual hand there (optional)")]
        public GameObject restMarker;
        [Tooltip("On a plan sent again after a reconnection, if the real hand already stands this close to its target, " +
                 "say grabbed/placed again (docs/protocol.md, Reconnecting)")]
        public float resendRadius = 0.02f;

        [Header("Scene")]
        [Tooltip("Virtual objects moved to the positions of every state (x, y; their height is kept)")]
        public SceneBinding[] virtualObjects = new SceneBinding[0];
        [Tooltip("Tracked real props sent with every pose (the real position wins on the server)")]
        public SceneBinding[] trackedProps = new SceneBinding[0];

        [Header("Poses")]
        [Range(1f, 200f)]
        [Tooltip("Poses per second (the server allows 400 messages/s per connection)")]
        public float poseRateHz = 90f;

        [Header("Events")]
        public UnityEvent onConnected = new UnityEvent();
        public UnityEvent onDisconnected = new UnityEvent();
        public UnityEvent onPlan = new UnityEvent();
        public UnityEvent onResetPrompt = new UnityEvent();
        public UnityEvent onResetClear = new UnityEvent();

        /// <summary>The runtime client (connection, local warp, last plan and state); null when disconnected.</summary>
        public Client Client { get; private set; }

        /// <summary>The real hand in the table frame, this frame.</summary>
        public Vec3 RealHandTable { get; private set; }

        /// <summary>The local warp's offset in the table frame, this frame.</summary>
        public Vec3 OffsetTable { get; private set; }

        private float _poseDebt;
        private readonly Dictionary<string, Vec3> _props = new Dictionary<string, Vec3>();

        // --- lifecycle ----------------------------------------------------------------------------

        private void OnEnable()
        {
            if (connectOnEnable)
                Connect();
        }

        private void OnDisable()
        {
            Disconnect();
        }

        /// <summary>Connect (again) with the fields above; reconnection after a loss is automatic.</summary>
        public void Connect()
        {
            Disconnect();
            Client = new Client(serverUrl, user, token, string.IsNullOrEmpty(session) ? null : session);
            Client.Connection.TlsFingerprint = string.IsNullOrEmpty(tlsFingerprint) ? null : tlsFingerprint;
            Client.Connected += n => onConnected.Invoke();
            Client.Disconnected += why =>
            {
                Debug.LogWarning("pihr: connection lost (" + why + "); reconnecting");
                onDisconnected.Invoke();
            };
            Client.PlanReceived += OnPlan;
            Client.ResetPrompted += p => onResetPrompt.Invoke();
            Client.ResetCleared += OnResetClear;
            Client.StateReceived += OnState;
            Client.ErrorReceived += e => Debug.LogWarning("pihr: error " + e.Code + ": " + e.Message);
            Client.Start();
        }

        /// <summary>Say bye and close.</summary>
        public void Disconnect()
        {
            if (Client == null)
                return;
            Client.Stop(TimeSpan.FromSeconds(1));
            Client = null;
        }

        private void Update()
        {
            if (Client == null || realHand == null)
                return;
            Client.Poll();  // the server's frames, raised here on the main thread
            RealHandTable = WorldToTable(realHand.position);
            _poseDebt += Time.unscaledDeltaTime * poseRateHz;
            if (_poseDebt >= 1f && Client.Connection.Welcomed)
            {
                _poseDebt = Mathf.Min(_poseDebt - 1f, 1f);
                Client.SendPose(RealHandTable, TrackedProps());
            }
        }

        private void LateUpdate()
        {
            if (Client == null || realHand == null)
                return;
            RealHandTable = WorldToTable(realHand.position);
            OffsetTable = Client.Offset(RealHandTable);
            if (applyWarp && virtualHand != null)
            {
                virtualHand.position = realHand.position + TableVectorToWorld(OffsetTable);
                if (copyRotation)
                    virtualHand.rotation = realHand.rotation;
            }
            if (resetPrompt != null)
            {
                if (Client.ResetPromptShown)
                    resetPrompt.transform.position = TableToWorld(Client.ResetPoint, targetHeight);
                if (resetPrompt.activeSelf != Client.ResetPromptShown)
                    resetPrompt.SetActive(Client.ResetPromptShown);
            }
        }

        // --- what the interaction system says (call from grab/release/touch scripts or UnityEvents) --

        /// <summary>The hand holds the planned prop.</summary>
        public void NotifyGrabbed() { if (Client != null) Client.SendGrabbed(); }

        /// <summary>The prop is down at the planned location.</summary>
        public void NotifyPlaced() { if (Client != null) Client.SendPlaced(); }

        /// <summary>The prop is down at <paramref name="worldPosition"/> (where it really stands).</summary>
        public void NotifyPlacedAt(Vector3 worldPosition) { if (Client != null) Client.SendPlaced(WorldToTable(worldPosition).XY); }

        /// <summary>The hand touched the reset point.</summary>
        public void NotifyResetDone() { if (Client != null) Client.SendResetDone(); }

        // --- server frames --------------------------------------------------------------------

        private void OnPlan(PlanMessage plan, bool again)
        {
            UpdateTargets();
            if (again && !plan.Reset && Vec3.DistanceXY(RealHandTable, plan.PhysicalTarget) <= resendRadius)
            {
                // a plan sent again is one the server has not seen carried out: the hand is on it already
                if (plan.IsPick) Client.SendGrabbed(); else Client.SendPlaced();
            }
            onPlan.Invoke();
        }

        private void OnResetClear()
        {
            UpdateTargets();
            onResetClear.Invoke();
        }

        /// <summary>The HaRT-style target of the redirection under way: real target, virtual target, warp origin.</summary>
        private void UpdateTargets()
        {
            Redirection r = Client.Warp.Active;
            if (r == null)
                return;
            if (realTarget != null) realTarget.position = TableToWorld(r.RealTarget, targetHeight);
            if (virtualTarget != null) virtualTarget.position = TableToWorld(r.VirtualTarget, targetHeight);
            if (warpOrigin != null) warpOrigin.position = TableToWorld(r.Origin, targetHeight);
        }

        private void OnState(StateMessage state)
        {
            foreach (SceneBinding b in virtualObjects)
            {
                Vec3 p;
                if (b == null || b.transform == null || !state.Objects.TryGetValue(b.id, out p))
                    continue;
                Vector3 now = b.transform.position;
                Vector3 there = TableToWorld(p, 0f);
                // keep the object's height above the table: move it on the table plane only
                Vector3 up = tableOrigin != null ? tableOrigin.up : Vector3.up;
                float height = Vector3.Dot(now - TableToWorld(Vec3.Zero, 0f), up);
                b.transform.position = there + up * height;
            }
            UserStatus me;
            if (restMarker != null && Client.Me != null && Client.Me.RestPoint.HasValue &&
                state.Users.TryGetValue(user, out me))
            {
                bool returning = me.Phase == "returning";
                if (returning)
                    restMarker.transform.position = TableToWorld(Client.Me.RestPoint.Value, targetHeight);
                restMarker.SetActive(returning);
            }
        }

        private Dictionary<string, Vec3> TrackedProps()
        {
            if (trackedProps == null || trackedProps.Length == 0)
                return null;
            _props.Clear();
            foreach (SceneBinding b in trackedProps)
                if (b != null && b.transform != null && !string.IsNullOrEmpty(b.id))
                    _props[b.id] = WorldToTable(b.transform.position).XY;
            return _props.Count > 0 ? new Dictionary<string, Vec3>(_props) : null;
        }

        // --- the table frame ------------------------------------------------------------------

        /// <summary>A Unity world point in the table frame.</summary>
        public Vec3 WorldToTable(Vector3 world)
        {
            Vector3 local = tableOrigin != null ? tableOrigin.InverseTransformPoint(world) : world;
            return TableFrame.FromUnityLocal(local.x, local.y, local.z);
        }

        /// <summary>A table point as a Unity world point, <paramref name="height"/> metres above the table plane.</summary>
        public Vector3 TableToWorld(Vec3 table, float height)
        {
            double ux, uy, uz;
            TableFrame.ToUnityLocal(table, out ux, out uy, out uz);
            var local = new Vector3((float)ux, (float)uy + height, (float)uz);
            return tableOrigin != null ? tableOrigin.TransformPoint(local) : local;
        }

        /// <summary>A table-frame vector (an offset) as a Unity world vector.</summary>
        public Vector3 TableVectorToWorld(Vec3 v)
        {
            double ux, uy, uz;
            TableFrame.ToUnityLocal(v, out ux, out uy, out uz);
            var local = new Vector3((float)ux, (float)uy, (float)uz);
            return tableOrigin != null ? tableOrigin.TransformVector(local) : local;
        }

        private void OnDrawGizmosSelected()
        {
            Transform t = tableOrigin != null ? tableOrigin : transform;
            Gizmos.color = Color.red;
            Gizmos.DrawLine(t.position, t.position + t.right * 0.2f);    // table x
            Gizmos.color = Color.green;
            Gizmos.DrawLine(t.position, t.position + t.forward * 0.2f);  // table y
            Gizmos.color = Color.blue;
            Gizmos.DrawLine(t.position, t.position + t.up * 0.2f);       // table z
        }
    }
}
