// pihr ↔ HaRT adapter (needs UnityEngine; outside Unity the tests type-check it against stub
// UnityEngine types). See docs/unity.md.
//
// Every frame: the tracked real hand, converted to the table frame, goes to the server as a pose
// (at poseRateHz); the virtual hand is placed at real hand + the local body warp's offset
// (Pihr.BodyWarp, computed from the last plan, so the rendered hand never waits for the
// network). Every plan feeds a HaRT-style redirection target: the real target, the virtual target
// and the warp origin transforms (e.g. the realPosition / virtualPosition of a HaRT
// VirtualToRealConnection and the RedirectionManager's warpOrigin). A reset prompt object is
// shown at the reset point from reset_prompt until reset_clear. The virtual objects stand where
// every state says; the one in a hand moves with that hand from the grab to the placement. Other
// users' virtual hands (state, up to 30 Hz while hands move) are eased to the frame rate
// (TryGetVirtualHand). session_done raises SessionDone / onSessionDone.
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
        [Tooltip("Virtual objects moved to the positions of every state (x, y; each keeps the height above the table it first had)")]
        public SceneBinding[] virtualObjects = new SceneBinding[0];
        [Tooltip("Move the object in a hand with that hand from the grab to the placement (yours from your plans; another " +
                 "user's as inferred from the states), then put it where it was placed")]
        public bool carryObjects = true;
        [Tooltip("Hide a virtual object once the state no longer lists it (a captured chess piece)")]
        public bool hideRemovedObjects = true;
        [Tooltip("Tracked real props sent with every pose (the real position wins on the server)")]
        public SceneBinding[] trackedProps = new SceneBinding[0];

        [Header("Other users")]
        [Tooltip("Height (m) above the table plane at which other users' hands are placed (state gives them on the plane)")]
        public float otherHandHeight = 0.05f;
        [Tooltip("Ease other users' hands to each new state over about this many seconds (0: jump to it)")]
        [Range(0f, 0.5f)]
        public float otherHandEasing = 0.05f;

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
        [Tooltip("The session is over (session_done): e.g. show a \"session over\" panel; the figures are in Done")]
        public UnityEvent onSessionDone = new UnityEvent();

        /// <summary>The runtime client (connection, local warp, last plan and state); null when disconnected.</summary>
        public Client Client { get; private set; }

        /// <summary>The real hand in the table frame, this frame.</summary>
        public Vec3 RealHandTable { get; private set; }

        /// <summary>The local warp's offset in the table frame, this frame.</summary>
        public Vec3 OffsetTable { get; private set; }

        /// <summary>The session is over: the server's figures (null until session_done; kept after Disconnect).</summary>
        public SessionDoneMessage Done { get; private set; }

        /// <summary>The session is over (once per ending, not again on a reconnection): for code;
        /// <see cref="onSessionDone"/> is the Inspector's.</summary>
        public event Action<SessionDoneMessage> SessionDone;

        private float _poseDebt;
        private readonly Dictionary<string, Vec3> _props = new Dictionary<string, Vec3>();
        /// <summary>Object id → its height above the table when it stood (first seen).</summary>
        private readonly Dictionary<string, float> _restHeight = new Dictionary<string, float>();
        /// <summary>Object id → (object − hand) in the world at the grab, while a hand carries it.</summary>
        private readonly Dictionary<string, Vector3> _grip = new Dictionary<string, Vector3>();
        /// <summary>Object id → the user carrying it.</summary>
        private readonly Dictionary<string, string> _carrier = new Dictionary<string, string>();
        private readonly HashSet<string> _hidden = new HashSet<string>();
        /// <summary>Other users' hands as shown (world), eased towards each state's.</summary>
        private readonly Dictionary<string, Vector3> _otherHands = new Dictionary<string, Vector3>();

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
            _grip.Clear();
            _carrier.Clear();
            _otherHands.Clear();
            Client = new Client(serverUrl, user, token, string.IsNullOrEmpty(session) ? null : session);
            Client.Connection.TlsFingerprint = string.IsNullOrEmpty(tlsFingerprint) ? null : tlsFingerprint;
            Client.Connected += n => onConnected.Invoke();
            Client client = Client;
            client.Disconnected += why =>
            {
                if (client.Connection.FatalError != null)  // auth, protocol, unknown_session, replaced, tls_pin
                    Debug.LogError("pihr: connection stopped for good (" + why + "); not reconnecting");
                else
                    Debug.LogWarning("pihr: connection lost (" + why + "); reconnecting");
                onDisconnected.Invoke();
            };
            Client.PlanReceived += OnPlan;
            Client.ResetPrompted += p => onResetPrompt.Invoke();
            Client.ResetCleared += OnResetClear;
            Client.StateReceived += OnState;
            Client.SessionDone += OnSessionDone;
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
            if (Client == null)
                return;
            EaseOtherHands(Time.unscaledDeltaTime);
            if (realHand != null)
            {
                RealHandTable = WorldToTable(realHand.position);
                OffsetTable = Client.Offset(RealHandTable);
                if (applyWarp && virtualHand != null)
                {
                    virtualHand.position = realHand.position + TableVectorToWorld(OffsetTable);
                    if (copyRotation)
                        virtualHand.rotation = realHand.rotation;
                }
            }
            if (resetPrompt != null)
            {
                if (Client.ResetPromptShown)
                    resetPrompt.transform.position = TableToWorld(Client.ResetPoint, targetHeight);
                if (resetPrompt.activeSelf != Client.ResetPromptShown)
                    resetPrompt.SetActive(Client.ResetPromptShown);
            }
            CarryObjects();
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
                if (b == null || b.transform == null || string.IsNullOrEmpty(b.id) || _grip.ContainsKey(b.id))
                    continue;  // one in a hand follows the hand (CarryObjects)
                Vec3 p;
                if (!state.Objects.TryGetValue(b.id, out p))
                {
                    if (hideRemovedObjects && b.transform.gameObject.activeSelf && _hidden.Add(b.id))
                        b.transform.gameObject.SetActive(false);  // off the board (a capture)
                    continue;
                }
                if (_hidden.Remove(b.id))
                    b.transform.gameObject.SetActive(true);
                PutDown(b, p);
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

        private void OnSessionDone(SessionDoneMessage done)
        {
            Done = done;
            Debug.Log("pihr: session over (" + done.Users.Count + " users, completion " + done.CompletionTimeS.ToString("F1") +
                      " s, reset rate " + done.ResetRate.ToString("F3") + ")");
            var h = SessionDone;
            if (h != null) h(done);
            onSessionDone.Invoke();
        }

        // --- hands and the objects they carry -------------------------------------------------

        /// <summary>Where <paramref name="uid"/>'s virtual hand is shown (world): this user's, the
        /// Virtual Hand (or real hand + offset without one); another's, from the states, <see cref="otherHandHeight"/> above the
        /// table and eased over <see cref="otherHandEasing"/>. False when not known (no state yet, or
        /// the user is not in the scene).</summary>
        public bool TryGetVirtualHand(string uid, out Vector3 world)
        {
            world = Vector3.zero;
            if (Client == null)
                return false;
            if (uid == user)
            {
                if (virtualHand != null)
                    world = virtualHand.position;  // the rendered hand (ours, or HaRT's with Apply Warp off)
                else if (realHand != null)
                    world = realHand.position + TableVectorToWorld(OffsetTable);
                else
                    return false;
                return true;
            }
            return _otherHands.TryGetValue(uid, out world);
        }

        /// <summary>Whether <paramref name="uid"/> is connected, as the last state says.</summary>
        public bool IsConnected(string uid)
        {
            UserStatus u;
            return Client != null && Client.State != null && Client.State.Users.TryGetValue(uid, out u) && u.Connected;
        }

        private void EaseOtherHands(float dt)
        {
            StateMessage state = Client.State;
            if (state == null)
                return;
            float follow = otherHandEasing > 0f ? 1f - (float)Math.Exp(-dt / otherHandEasing) : 1f;
            foreach (var kv in state.Users)
            {
                if (kv.Key == user || !kv.Value.HandVirtual.HasValue)
                    continue;
                Vector3 target = TableToWorld(kv.Value.HandVirtual.Value, otherHandHeight);
                Vector3 shown;
                _otherHands[kv.Key] = _otherHands.TryGetValue(kv.Key, out shown) ? shown + (target - shown) * follow : target;
            }
        }

        /// <summary>The object in a hand follows it: held at the grip it had at the grab; released,
        /// it stands where it was placed (for this user at once at the place plan's virtual target,
        /// as the next state will say), at its resting height.</summary>
        private void CarryObjects()
        {
            foreach (SceneBinding b in virtualObjects)
            {
                if (b == null || b.transform == null || string.IsNullOrEmpty(b.id))
                    continue;
                string carrier = carryObjects ? Carrier(b.id) : null;
                Vector3 hand;
                if (carrier != null && TryGetVirtualHand(carrier, out hand))
                {
                    Vector3 grip;
                    if (!_grip.TryGetValue(b.id, out grip))
                    {
                        RestHeight(b);
                        grip = _grip[b.id] = b.transform.position - hand;
                        _carrier[b.id] = carrier;
                    }
                    b.transform.position = hand + grip;
                    continue;
                }
                if (!_grip.Remove(b.id))
                    continue;
                string was;
                _carrier.TryGetValue(b.id, out was);
                _carrier.Remove(b.id);
                PlanMessage plan = Client.Warp.Plan;
                Vec3 p;
                if (was == user && plan != null && !plan.IsPick && plan.Object == b.id && Client.Warp.Stage == WarpStage.Placed)
                    PutDown(b, plan.VirtualTarget);
                else if (Client.State != null && Client.State.Objects.TryGetValue(b.id, out p))
                    PutDown(b, p);
                else
                    PutDown(b, WorldToTable(b.transform.position));
            }
        }

        /// <summary>Who carries <paramref name="obj"/>: this user (from its plans) or another (inferred).</summary>
        private string Carrier(string obj)
        {
            return Client.CarriedObject == obj ? user : Client.Carried.HolderOf(obj);
        }

        /// <summary>The object on the table at <paramref name="table"/> (x, y), at the height above the
        /// table it first had.</summary>
        private void PutDown(SceneBinding b, Vec3 table)
        {
            Vector3 up = tableOrigin != null ? tableOrigin.up : Vector3.up;
            b.transform.position = TableToWorld(table.XY, 0f) + up * RestHeight(b);
        }

        private float RestHeight(SceneBinding b)
        {
            float h;
            if (!_restHeight.TryGetValue(b.id, out h))
            {
                Vector3 up = tableOrigin != null ? tableOrigin.up : Vector3.up;
                h = _restHeight[b.id] = Vector3.Dot(b.transform.position - TableToWorld(Vec3.Zero, 0f), up);
            }
            return h;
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
